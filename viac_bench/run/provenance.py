"""Where a result came from: package versions, the git commit (and its local changes), the host and its
hardware."""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata as md
import os
import platform
import subprocess
import sys
import uuid
from pathlib import Path
from typing import Any

from viac_bench.core.registry import GROUPS
from viac_bench.results.store import DIRTY_DIFF
from viac_bench.run import allocator

#: Distributions whose versions every stored run records (those that are installed), besides every plugin.
PACKAGES = (
    "viac-bench",
    "viac-bench-tasks",
    "viac-bench-agents",
    "torch",
    "numpy",
    "gymnasium",
    "mujoco",
    "dm-control",
    "shimmy",
    "gymnasium-robotics",
    "metaworld",
    "pettingzoo",
    "mpe2",
)


def plugin_distributions() -> list[str]:
    """Every installed distribution that registers a suite, an algorithm or an operator (third parties'
    included): a result depends on the plugin that provided its task or agent, so its version is recorded."""

    names = {ep.dist.name for g in GROUPS.values() for ep in md.entry_points(group=g) if ep.dist is not None}
    return sorted(names)


def package_versions(extra: tuple[str, ...] = ()) -> dict[str, str]:
    out = {}
    for name in dict.fromkeys(PACKAGES + tuple(plugin_distributions()) + extra):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            continue
    return out


def _git(root: Path, *args: str) -> str:
    return subprocess.run(
        ["git", "-C", str(root), *args], capture_output=True, text=True, timeout=5, check=True
    ).stdout


#: The folder of the viac-bench package: its git checkout (if it is one) is the code a run ran.
PACKAGE_ROOT = Path(__file__).resolve().parents[1]


@functools.cache
def git_state(root: Path = PACKAGE_ROOT) -> tuple[str | None, str | None]:
    """The commit of the git checkout holding `root` (with `+dirty` when its tracked files have local
    changes), and those changes as `git diff HEAD` prints them (None when clean, or not a checkout)."""
    try:
        commit = _git(root, "rev-parse", "HEAD").strip()
        dirty = _git(root, "status", "--porcelain", "--untracked-files=no").strip()
        diff = _git(root, "diff", "HEAD", "--no-ext-diff", "--no-color") if dirty else None
    except (OSError, subprocess.SubprocessError):
        return None, None
    if not commit:
        return None, None
    return commit + ("+dirty" if dirty else ""), diff


def diff_hash(diff: str) -> str:
    """The name a dirty attempt's changes are recorded under: the SHA-256 of their diff, so two attempts
    with the same local changes can be told from two with different ones."""
    return hashlib.sha256(diff.encode("utf-8", "surrogateescape")).hexdigest()


@functools.cache
def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


@functools.cache
def machine_hash() -> str:
    """A stable, anonymous name of this machine: 12 hex digits of the SHA-256 of its systemd/D-Bus machine
    id (stable across reboots, distinct between installs), else of its network hardware address (Python's
    `uuid.getnode`), else of its host name."""
    for path in ("/etc/machine-id", "/var/lib/dbus/machine-id"):
        try:
            ident = Path(path).read_text().strip()
        except OSError:
            continue
        if ident:
            return hashlib.sha256(ident.encode()).hexdigest()[:12]
    node = uuid.getnode()
    # A node id with the multicast bit set is random (no hardware address found): not stable, so not used.
    ident = f"{node:012x}" if not (node >> 40) & 1 else platform.node()
    return hashlib.sha256(ident.encode()).hexdigest()[:12]


def host_id() -> str:
    """What tells machines apart in a store: the CPU model (what timings depend on most) and the machine's
    hash (`machine_hash`), e.g. ``AMD EPYC 7B13 #3f2a9c01d4e5``. Host names do not: VMs often share one."""
    return f"{cpu_model()} #{machine_hash()}"


def provenance(torch_threads: int | None = None, device: str | None = None) -> dict[str, Any]:
    """Everything a stored run records about where it ran. Cheap: torch is only asked if already imported."""
    gpu = None
    torch = sys.modules.get("torch")
    if torch is not None and torch.cuda.is_available():
        gpu = torch.cuda.get_device_name(0)
    commit, diff = git_state()
    return {
        "packages": package_versions(),
        "git_commit": commit,
        # A dirty attempt's changes: their hash in every record of the attempt, the diff itself kept once,
        # in the store's `attempts` table (`DIRTY_DIFF` is taken out of the provenance there).
        "git_dirty_diff_sha256": diff_hash(diff) if diff is not None else None,
        DIRTY_DIFF: diff,
        "host": platform.node(),
        "host_id": host_id(),
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "cpu": cpu_model(),
        "cpu_count": os.cpu_count(),
        "gpu": gpu,
        "torch_threads": torch_threads
        if torch_threads is not None
        else (torch.get_num_threads() if torch else None),
        "device": device,
        "malloc": allocator.status(),
    }
