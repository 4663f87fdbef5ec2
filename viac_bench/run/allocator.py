"""The C allocator's settings for a training process (glibc `mallopt`): keep large tensors on the heap.

glibc serves every allocation above its mmap threshold (128 KiB at start, raised dynamically to at most the
size of the largest block freed so far) with a fresh `mmap`, and returns freed heap memory above the trim
threshold to the kernel. A training step allocates and frees the same activation tensors every update, so
with the defaults those tensors are fresh pages each time and every page is a zero-fill fault: on this
project's 2-core machine the [2, 64 x 256, 256] activations of a best-of-64 target cost more in page faults
than in matmuls. `tune()` raises the mmap threshold to glibc's maximum (32 MiB on 64-bit), keeps up to
1 GiB of freed memory for reuse and grows the heap in 256 MiB steps (address space; pages count once
touched). What it changes for each agent's update is measured by `benchmarks/throughput.py --only cost`
(benchmarks/results/throughput.md): most for best-of-n targets, whose activations are the largest.

Cost: a process keeps up to 1 GiB of freed heap instead of handing it back (the replay buffer is one large
block above the threshold and is unaffected). Set `VIAC_BENCH_MALLOC=default` to leave glibc's defaults.
Elsewhere than glibc (macOS, musl) this does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys
from typing import Any

from viac_bench.contracts.errors import UsageError

# mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD = -1
_M_TOP_PAD = -2
_M_MMAP_THRESHOLD = -3

MMAP_THRESHOLD = 32 * 1024 * 1024  # glibc's ceiling for M_MMAP_THRESHOLD on 64-bit (HEAP_MAX_SIZE / 2)
TRIM_THRESHOLD = 1024 * 1024 * 1024
TOP_PAD = 256 * 1024 * 1024

ENV_VAR = "VIAC_BENCH_MALLOC"
CHOICES = ("tuned", "default")
_state: dict[str, Any] = {}


def _libc() -> Any | None:
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:
        return None
    return libc if hasattr(libc, "mallopt") and hasattr(libc, "gnu_get_libc_version") else None


def tune() -> str:
    """Apply the settings once per process; returns what holds now: `tuned`, `default` (opted out with
    VIAC_BENCH_MALLOC=default) or `unsupported` (not glibc). Idempotent; safe to call from every run."""
    if "status" in _state:
        return str(_state["status"])
    choice = check()
    libc = _libc()
    if choice == "default":
        status = "default"
    elif libc is None:
        status = "unsupported"
    else:
        ok = all(
            libc.mallopt(param, value) == 1
            for param, value in (
                (_M_MMAP_THRESHOLD, MMAP_THRESHOLD),
                (_M_TRIM_THRESHOLD, TRIM_THRESHOLD),
                (_M_TOP_PAD, TOP_PAD),
            )
        )
        status = "tuned" if ok else "unsupported"
    _state["status"] = status
    return status


def check() -> str:
    """The choice `VIAC_BENCH_MALLOC` makes (`tuned` when unset); a bad value is a one-line `UsageError`
    (`viac-bench run` checks it before anything starts)."""

    choice = os.environ.get(ENV_VAR, "tuned")
    if choice not in CHOICES:
        raise UsageError(f"{ENV_VAR}={choice!r} is not a choice; valid: {', '.join(CHOICES)}")
    return choice


def status() -> str | None:
    """What `tune()` did in this process (None: not called)."""
    return _state.get("status")
