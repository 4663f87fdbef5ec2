"""Where a result came from: package versions, the git commit, the host and its hardware."""

from __future__ import annotations

import functools
import importlib.metadata as md
import os
import platform
import subprocess
import sys
from pathlib import Path
from typing import Any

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
    from viac_bench.core.registry import GROUPS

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


@functools.cache
def git_commit() -> str | None:
    """The commit of the viac-bench checkout in use (with `+dirty` when it has local changes), if any."""
    root = Path(__file__).resolve().parents[1]
    try:
        commit = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("+dirty" if dirty else "") if commit else None


@functools.cache
def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def provenance(torch_threads: int | None = None, device: str | None = None) -> dict[str, Any]:
    """Everything a stored run records about where it ran. Cheap: torch is only asked if already imported."""
    gpu = None
    torch = sys.modules.get("torch")
    if torch is not None and torch.cuda.is_available():
        gpu = torch.cuda.get_device_name(0)
    return {
        "packages": package_versions(),
        "git_commit": git_commit(),
        "host": platform.node(),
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
