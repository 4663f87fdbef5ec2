"""Env builders that break on purpose, for the in-process failure-isolation tests: the fault wrapper of the
misbehaving-plugin fixture (tests/plugins/viac-bench-faulty, which tests/test_faulty_plugin.py installs),
imported from its source folder. Importable by spawned workers (the tests folder is on their sys.path, and
importing this module puts the fixture's folder there too), so specs built from them pickle by reference."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
from viac_bench_tasks._builders import gym_env

from viac_bench.contracts import Normalizer, TaskSpec

_FIXTURE = str(Path(__file__).resolve().parent / "plugins" / "viac-bench-faulty")
if _FIXTURE not in sys.path:
    sys.path.append(_FIXTURE)

from viac_bench_faulty.envs import Faulty  # noqa: E402 - found through the path set just above


def exploding(spec: TaskSpec, seed: int) -> gym.Env:
    """Pendulum whose training env raises at its 300th step (like dm_control's PhysicsError)."""
    return Faulty(gym_env(spec, seed), "raise", at=300)


def nan_reward(spec: TaskSpec, seed: int) -> gym.Env:
    """Pendulum whose rewards turn NaN from its 300th step: the critic loss goes NaN."""
    return Faulty(gym_env(spec, seed), "nan-reward", at=300)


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
