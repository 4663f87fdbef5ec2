"""What a task leaves behind and what it declares: no files in the temp folder, upstream's observation bounds.

Parametrized over the registry, as the conformance tests are.
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from viac_bench_tasks._builders import robotics_env

from viac_bench.core import registry
from viac_bench.envs import make_env

SPECS, _ = registry.task_index()
HEAVY_FAMILIES = {"metaworld"}  # about 4 s per make (MT1 builds 50 goal variations)
ROBOTICS = [t for t, s in SPECS.items() if s.builder is robotics_env]
# Gymnasium-Robotics' maze families (PointMaze, AntMaze) write their model into the temp folder.
MAZES = [t for t in ROBOTICS if "Maze_" in SPECS[t].upstream_id]


@pytest.fixture
def temp_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A fresh, empty folder as the process's temp folder (what `tempfile.gettempdir()` gives)."""
    folder = tmp_path / "tmp"
    folder.mkdir()
    monkeypatch.setenv("TMPDIR", str(folder))
    monkeypatch.setattr(tempfile, "tempdir", str(folder))
    return folder


def test_the_registry_has_both_maze_families() -> None:
    assert {SPECS[t].upstream_id.split("_")[0] for t in MAZES} == {"PointMaze", "AntMaze"}


@pytest.mark.parametrize("task_id", ROBOTICS)
def test_a_robotics_env_leaves_nothing_in_the_temp_folder(task_id: str, temp_folder: Path) -> None:
    spec = SPECS[task_id]
    env = make_env(spec, 0)
    assert list(temp_folder.iterdir()) == []
    assert tempfile.tempdir == str(temp_folder), "the build must restore the temp folder it changed"
    first, _ = env.reset(seed=1)  # the env works without the files its build wrote
    rng = np.random.default_rng(0)
    for _ in range(5):
        obs, reward, *_ = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
    assert np.all(np.isfinite(obs)) and np.isfinite(reward) and not np.array_equal(obs, first)
    env.close()
    assert list(temp_folder.iterdir()) == []


@pytest.mark.parametrize("task_id", MAZES)
def test_upstream_leaves_the_maze_file_that_the_builder_removes(task_id: str, temp_folder: Path) -> None:
    """The fault the builder works around is real: built directly, upstream leaves its maze's model."""
    import gymnasium_robotics

    spec = SPECS[task_id]
    gym.register_envs(gymnasium_robotics)
    gym.make(spec.upstream_id, disable_env_checker=True, **spec.kwargs).close()
    left = sorted(p.name for p in temp_folder.iterdir())
    assert len(left) == 1 and left[0].endswith(".xml"), (
        f"upstream left {left}: if it no longer leaves its maze file, _builders._private_tempdir can go"
    )
    make_env(spec, 0).close()
    assert sorted(p.name for p in temp_folder.iterdir()) == left


def test_a_failed_maze_build_leaves_nothing_and_restores_the_temp_folder(temp_folder: Path) -> None:
    spec = SPECS["robotics/AntMaze_UMaze-v1"]
    # The maze file is written before the ant is built, which rejects the unknown argument.
    broken = dataclasses.replace(spec, kwargs={**spec.kwargs, "not_an_ant_argument": 1})
    with pytest.raises(TypeError, match="not_an_ant_argument"):
        make_env(broken, 0)
    assert list(temp_folder.iterdir()) == []
    assert tempfile.tempdir == str(temp_folder)


# --- observation bounds: upstream's, flattened ------------------------------------------------------------


def _param(tid: str) -> Any:
    marks = [pytest.mark.heavy, pytest.mark.slow] if SPECS[tid].family in HEAVY_FAMILIES else []
    return pytest.param(tid, marks=marks, id=tid)


def _flat_bounds(parts: list[Any]) -> tuple[np.ndarray, np.ndarray]:
    low = np.concatenate([np.ravel(p.low) for p in parts]).astype(np.float32)
    high = np.concatenate([np.ravel(p.high) for p in parts]).astype(np.float32)
    return low, high


def _upstream_parts(spec: Any) -> list[Any]:
    """The Box spaces of the builder's env that the flat observation concatenates, in order."""
    up = spec.builder(spec, 0)
    if spec.team_reward is not None:  # a PettingZoo parallel env: every agent's observation, in order
        return [up.observation_space(a) for a in up.possible_agents]
    space = up.observation_space
    if not isinstance(space, gym.spaces.Dict):
        return [space]
    if {"observation", "achieved_goal", "desired_goal"} <= set(space.spaces):
        return [space["observation"], space["desired_goal"]]
    return list(space.spaces.values())


@pytest.mark.parametrize("task_id", [_param(t) for t in SPECS])
def test_observation_bounds_are_upstreams(task_id: str, temp_folder: Path) -> None:
    """The flat space keeps upstream's bounds (infinite only where upstream's are), and observations lie
    within them. The envs made here leave nothing in the temp folder, whatever their family."""
    spec = SPECS[task_id]
    low, high = _flat_bounds(_upstream_parts(spec))
    env = make_env(spec, 0)
    space = env.observation_space
    np.testing.assert_array_equal(space.low, low)
    np.testing.assert_array_equal(space.high, high)
    obs, _ = env.reset()
    assert space.contains(obs), f"reset: {obs} outside {space}"
    rng = np.random.default_rng(0)
    for i in range(20):
        obs, *_ = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        assert space.contains(obs), f"step {i}: {obs} outside {space}"
    if spec.family == "metaworld":  # upstream's own space once a task is set, which each step clips to
        live = env.env.unwrapped.sawyer_observation_space
        np.testing.assert_array_equal(space.low, live.low.astype(np.float32))
        np.testing.assert_array_equal(space.high, live.high.astype(np.float32))
    if spec.goal_conditioned:
        upstream, goal_env = spec.builder(spec, 0), make_env(spec, 0, goal_env=True)
        up, goal = upstream.observation_space, goal_env.observation_space
        for key in ("observation", "achieved_goal", "desired_goal"):
            np.testing.assert_array_equal(goal[key].low, np.ravel(up[key].low).astype(np.float32))
            np.testing.assert_array_equal(goal[key].high, np.ravel(up[key].high).astype(np.float32))
        upstream.close(), goal_env.close()
    env.close()
    assert list(temp_folder.iterdir()) == []


def test_pendulum_keeps_its_finite_bounds() -> None:
    """The case users saw: Pendulum's upstream bounds are finite (cos, sin in [-1, 1], speed in [-8, 8])."""
    space = make_env(SPECS["classic/Pendulum-v1"], 0).observation_space
    np.testing.assert_array_equal(space.low, [-1.0, -1.0, -8.0])
    np.testing.assert_array_equal(space.high, [1.0, 1.0, 8.0])
