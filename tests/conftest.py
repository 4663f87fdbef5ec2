"""Shared test helpers. Tests use the real installed distributions and their entry points."""

from __future__ import annotations

import atexit
import os
import secrets
import shutil
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
# Read by Ray once, when imported: the node's IP is then the loopback address, so every Ray server a test
# starts (in process or in a subprocess, which inherits this) listens on 127.0.0.1 only.
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")


def _ray_token_for_tests() -> None:
    """Ray 2.61 turns token authentication on by default: `ray start --head` refuses to start without a
    token, and `ray.init()` writes one to ~/.ray/auth_token when none is there. Every Ray process of the
    tests (in process, heads and drivers in subprocesses, which inherit the variable) shares one token of
    their own instead, so a fresh machine needs none and the user's ~/.ray is never written."""
    if "RAY_AUTH_TOKEN_PATH" in os.environ or "RAY_AUTH_TOKEN" in os.environ:
        return
    folder = Path(tempfile.mkdtemp(prefix="vb-ray-token-"))
    token = folder / "auth_token"
    token.write_text(secrets.token_hex(32))
    token.chmod(0o600)
    os.environ["RAY_AUTH_TOKEN_PATH"] = str(token)
    atexit.register(shutil.rmtree, folder, ignore_errors=True)


_ray_token_for_tests()

import torch  # noqa: E402

# Two cores: one intra-op thread per test process keeps small-tensor tests fast and timings stable.
torch.set_num_threads(1)

REPO = Path(__file__).resolve().parents[1]


def cli(
    *args: str, cwd: Path | None = None, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    """Run the real `viac-bench` console script of this environment. Its OpenMP threads wait passively
    (`OMP_WAIT_POLICY`, unless the caller sets it): spinning threads of parallel tests on a small machine
    otherwise starve each other far past the timeout; the numbers computed do not depend on it."""
    exe = Path(sys.executable).with_name("viac-bench")
    env = dict(os.environ if env is None else env)
    env.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    return subprocess.run(
        [str(exe), *args], capture_output=True, text=True, cwd=cwd, env=env, timeout=300, check=False
    )


def make_distribution(
    root: Path, name: str, version: str, entry_points: str, modules: dict[str, str]
) -> Path:
    """Write a real (unpacked, importable) distribution under `root`: a *.dist-info with METADATA and
    entry_points.txt, and its modules. Putting `root` on sys.path / PYTHONPATH installs it."""
    info = root / f"{name.replace('-', '_')}-{version}.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
    (info / "entry_points.txt").write_text(textwrap.dedent(entry_points))
    for rel, source in modules.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(source))
    return root


@pytest.fixture
def plugin_env(tmp_path: Path):
    """Returns a function that installs a throwaway distribution and gives the env for a subprocess."""

    def install(name: str, version: str, entry_points: str, modules: dict[str, str]) -> dict[str, str]:
        root = make_distribution(tmp_path / name, name, version, entry_points, modules)
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(root), env.get("PYTHONPATH", "")]))
        return env

    return install
