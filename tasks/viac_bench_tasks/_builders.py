"""Builders of upstream envs, one per family. Heavy imports happen inside them, never at module level."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import threading
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import types
    from collections.abc import Iterator

    import gymnasium

    from viac_bench.contracts import ParallelEnv, TaskSpec

# Headless rendering must be chosen before mujoco is first imported.
os.environ.setdefault("MUJOCO_GL", "egl")


def gym_env(spec: TaskSpec, seed: int) -> gymnasium.Env:
    """A Gymnasium env (classic control, MuJoCo), with the spec's horizon as its time limit."""
    import gymnasium as gym

    return gym.make(spec.upstream_id, max_episode_steps=spec.horizon, disable_env_checker=True, **spec.kwargs)


def dmc_env(spec: TaskSpec, seed: int) -> gymnasium.Env:
    """A DeepMind Control task through shimmy. No action repeat; shimmy truncates at 1000 steps (the
    dm_control time limit, discount 1 at the last step) and seeds the physics through `reset(seed=...)`."""
    import gymnasium as gym
    import shimmy

    gym.register_envs(shimmy)
    return gym.make(spec.upstream_id, disable_env_checker=True, **spec.kwargs)


def robotics_env(spec: TaskSpec, seed: int) -> gymnasium.Env:
    """A Gymnasium-Robotics env (Fetch, Shadow hand, mazes, Adroit), built so that it leaves no file behind
    (`_private_tempdir`)."""
    import gymnasium as gym

    gym.register_envs(_import_robotics(spec.upstream_id))
    with _private_tempdir():
        return gym.make(
            spec.upstream_id, max_episode_steps=spec.horizon, disable_env_checker=True, **spec.kwargs
        )


_tempdir_lock = threading.Lock()


@contextlib.contextmanager
def _private_tempdir() -> Iterator[None]:
    """Within the block, `tempfile`'s default folder is a fresh private one, removed (with whatever was
    written into it) when the block ends, even by an exception.

    Gymnasium-Robotics' maze envs (PointMaze, AntMaze: `Maze.make_maze` in envs/maze/maze_v4.py and
    maze.py, 1.2-1.4.2) write the maze's MuJoCo model as `ant_maze<time>.xml` into the parent of a
    `tempfile.TemporaryDirectory()`, that is `tempfile.gettempdir()`, and never remove it: one file per
    env made, thousands in a campaign. No argument of theirs moves it, so the build runs with
    `tempfile.tempdir` (the module's documented setting for its default folder) pointed here. The file is
    needed only while the env is built: MuJoCo compiles it into the env's model in the constructor and
    never reads it again, so the folder goes as soon as `make` returns, and nothing is left even when a
    worker is killed before it could close its env. A private folder per build also keeps two envs made
    in the same clock tick (upstream's only name) from sharing one file.

    `tempfile.tempdir` is global to the process: builds are serialized by a lock, and another thread that
    creates a temporary file during a build gets it in this folder (and loses it when the build ends).
    """
    with _tempdir_lock:
        before = tempfile.tempdir
        folder = tempfile.mkdtemp(prefix="viac-bench-build-")
        tempfile.tempdir = folder
        try:
            yield
        finally:
            tempfile.tempdir = before
            shutil.rmtree(folder, ignore_errors=True)


def _import_robotics(upstream_id: str) -> types.ModuleType:
    """gymnasium_robotics, imported without its release notice unless the notice concerns `upstream_id`.

    On import, gymnasium-robotics 1.2.1-1.4.2 prints a notice (from farama_notifications) that the rewards
    of AdroitHand{Relocate,Hammer,Door}Dense-v1 (registered as `AdroitHand{...}-v1`) changed without a
    version bump. The Sparse-v1 variants the `sparse` suite uses pay 10 on success and -0.1 otherwise, a
    branch the change did not touch (and the suite scores success, not reward), so for them the notice is
    noise. It is shown when a task it names is made; anything else written to stderr during the import
    passes through.
    """
    import io
    import sys

    global _robotics_notice
    if "gymnasium_robotics" not in sys.modules:
        captured = io.StringIO()
        with contextlib.redirect_stderr(captured):
            import gymnasium_robotics
        text = captured.getvalue()
        notice = _release_notice("gymnasium_robotics", gymnasium_robotics.__version__)
        if notice and notice in text:
            text = text.replace(notice + "\n", "", 1)
            _robotics_notice = notice
        sys.stderr.write(text)
    dense = upstream_id.replace("-v", "Dense-v")  # the notice's name of a dense Adroit id
    if _robotics_notice and (upstream_id in _robotics_notice or dense in _robotics_notice):
        print(_robotics_notice, file=sys.stderr)
        _robotics_notice = ""  # once per process, as upstream prints it
    return sys.modules["gymnasium_robotics"]


_robotics_notice = ""


def _release_notice(package: str, version: str) -> str:
    try:
        from farama_notifications import notifications
    except ImportError:
        return ""
    return str(notifications.get(package, {}).get(version, ""))


def metaworld_env(spec: TaskSpec, seed: int) -> gymnasium.Env:
    """A Meta-World v3 task as MT1: each reset draws one of the task's 50 goal variations.

    The variations are fixed by the seed given to `gymnasium.make`. Meta-World ignores a seed passed to
    `reset` (`SawyerXYZEnv.reset` says so) and draws the variation before resetting, so `SeedsResets`
    seeds the env's generator first: a reset with a seed is then a function of that seed alone.

    The observation space is the one the observations live in. Meta-World (3.x) declares its space when
    the env is built, partially observable: the goal's entries (the last ones) bounded to [0, 0]. MT1's
    tasks show the goal; setting one recomputes `sawyer_observation_space` with the goal's entries in
    `goal_space` (and each step clips the observation to it), but the env's `observation_space` stays the
    stale one, which the observed goal lies outside.
    """
    import gymnasium as gym
    import metaworld
    import numpy as np

    from viac_bench_tasks._wrappers import SeedsResets

    gym.register_envs(metaworld)
    # upstream_id is the Meta-World env name (e.g. `reach-v3`); MT1 applies its own 500-step time limit.
    env = SeedsResets(
        gym.make(
            "Meta-World/MT1", env_name=spec.upstream_id, seed=seed, disable_env_checker=True, **spec.kwargs
        )
    )
    base: Any = env.unwrapped
    declared, goal = base.observation_space, base.goal_space
    low, high = np.array(declared.low), np.array(declared.high)
    low[-goal.shape[0] :], high[-goal.shape[0] :] = goal.low, goal.high
    env.observation_space = gym.spaces.Box(low, high, dtype=declared.dtype)
    return env


def pettingzoo_env(spec: TaskSpec, seed: int) -> ParallelEnv:
    """A PettingZoo parallel env; `make_multiagent_env` wraps it into the multi-agent task interface
    and `make_env` puts it under one centralized controller.

    `upstream_id` is the env's module (e.g. `pettingzoo.sisl.multiwalker_v9`); the env applies its own
    `max_cycles` time limit, set from the spec's horizon.
    """
    import importlib

    module = importlib.import_module(spec.upstream_id)
    env: ParallelEnv = module.parallel_env(max_cycles=spec.horizon, **spec.kwargs)
    return env
