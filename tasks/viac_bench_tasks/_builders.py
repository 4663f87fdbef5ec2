"""Builders of upstream envs, one per family. Heavy imports happen inside them, never at module level."""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import gymnasium

    from viac_bench.api import TaskSpec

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
    """A Gymnasium-Robotics env (Fetch, Shadow hand, mazes, Adroit)."""
    import gymnasium as gym
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    return gym.make(spec.upstream_id, max_episode_steps=spec.horizon, disable_env_checker=True, **spec.kwargs)


def metaworld_env(spec: TaskSpec, seed: int) -> gymnasium.Env:
    """A Meta-World v3 task as MT1: each reset draws one of the task's 50 goal variations.

    Meta-World ignores reset seeds for its task sampling: the seed must go to `gymnasium.make`.
    """
    import gymnasium as gym
    import metaworld

    gym.register_envs(metaworld)
    # upstream_id is the Meta-World env name (e.g. `reach-v3`); MT1 applies its own 500-step time limit.
    return gym.make(
        "Meta-World/MT1", env_name=spec.upstream_id, seed=seed, disable_env_checker=True, **spec.kwargs
    )


def pettingzoo_env(spec: TaskSpec, seed: int) -> gymnasium.Env:
    """A PettingZoo parallel env under one centralized controller (`viac_bench.envs.CentralizedParallelEnv`).

    `upstream_id` is the env's module (e.g. `pettingzoo.sisl.multiwalker_v9`); the env applies its own
    `max_cycles` time limit, set from the spec's horizon.
    """
    import importlib

    from viac_bench.envs import CentralizedParallelEnv

    module = importlib.import_module(spec.upstream_id)
    return CentralizedParallelEnv(module.parallel_env(max_cycles=spec.horizon, **spec.kwargs))
