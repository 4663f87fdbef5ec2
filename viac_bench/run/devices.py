"""Which torch device a run trains on: `auto` (the default) picks CUDA when torch sees a GPU, else the CPU.

The device is how a run executes, not what it is: it is not part of a run's key, and the provenance each
run stores records the device it trained on (numbers differ across devices by float reassociation and by
the device's own random-number streams). An algorithm trains on a device other than the CPU only if it
declares `supports_device` (the built-in td3, sac and td7 do); `AgentSpec.build` refuses the others.
"""

from __future__ import annotations

import glob
import os
import re
import sys

from viac_bench.contracts.errors import UsageError

CHOICES = ("auto", "cpu", "cuda", "cuda:N")
_VALID = re.compile(r"^(auto|cpu|cuda(:\d+)?)$")


def check(device: str | None) -> str:
    """`device` if it is spelled validly (None: `auto`), without asking torch; UsageError otherwise."""
    name = "auto" if device is None else str(device).strip()
    if not _VALID.match(name):
        raise UsageError(f"device={device!r} is not a device; valid: {', '.join(CHOICES)}")
    return name


def gpu_driver_present() -> bool:
    """Whether this machine could have a device torch calls CUDA: on Linux an NVIDIA device file or AMD's
    compute device (ROCm's torch also says `cuda`); never on macOS; elsewhere assumed. Where it says no,
    `torch.cuda.is_available()` is False, and asking torch would cost a command the seconds of its import."""
    if sys.platform == "darwin":
        return False
    if sys.platform.startswith("linux"):
        return bool(glob.glob("/dev/nvidia[0-9]*")) or os.path.exists("/dev/kfd")
    return True


def resolve(device: str | None) -> str:
    """The concrete device (`cpu`, `cuda`, `cuda:N`) for `device`; `auto` -> `cuda` if available, else `cpu`.
    A CUDA device on a machine without one is a UsageError naming what this machine has."""
    name = check(device)
    if name == "cpu" or (name == "auto" and not gpu_driver_present()):
        return "cpu"
    # lazy: torch, which the driver and the commands that never train do not import
    import torch  # here only: the driver's commands otherwise never import torch

    has_cuda = torch.cuda.is_available()
    if name == "auto":
        return "cuda" if has_cuda else "cpu"
    if name.startswith("cuda"):
        count = torch.cuda.device_count() if has_cuda else 0
        index = int(name.split(":")[1]) if ":" in name else 0
        if index >= count:
            here = "auto, cpu" + (f", cuda:0..cuda:{count - 1}" if count else "")
            raise UsageError(f"device={name!r}: this machine has {count} CUDA device(s); valid here: {here}")
    return name
