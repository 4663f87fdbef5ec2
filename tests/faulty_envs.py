"""Env builders that break on purpose, for failure-isolation tests. Importable by spawned workers (the
tests folder is on their sys.path), so specs built from them pickle by reference."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
from viac_bench_tasks._builders import gym_env

from viac_bench.api import Normalizer, TaskSpec


class _Faulty(gym.Wrapper):
    def __init__(self, env: gym.Env, at: int, mode: str) -> None:
        super().__init__(env)
        self.at, self.mode, self.t = at, mode, 0

    def step(self, action: Any) -> Any:
        self.t += 1
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self.t >= self.at:
            if self.mode == "raise":
                raise RuntimeError(f"PhysicsError: simulation unstable at step {self.t}")
            reward = float("nan")
        return obs, reward, terminated, truncated, info


def exploding(spec: TaskSpec, seed: int) -> gym.Env:
    """Pendulum whose training env raises at its 300th step (like dm_control's PhysicsError)."""
    return _Faulty(gym_env(spec, seed), 300, "raise")


def nan_reward(spec: TaskSpec, seed: int) -> gym.Env:
    """Pendulum whose rewards turn NaN from its 300th step: the critic loss goes NaN."""
    return _Faulty(gym_env(spec, seed), 300, "nan")


def faulty_task(builder: Any, name: str) -> TaskSpec:
    return TaskSpec(
        family="test",
        name=name,
        version=1,
        upstream_id="Pendulum-v1",
        builder=builder,
        horizon=200,
        normalizer=Normalizer(-1500.0, 0.0, "test"),
    )
