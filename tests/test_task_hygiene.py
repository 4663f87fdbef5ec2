"""What a task leaves behind: nothing in the temp folder.

Parametrized over the registry, as the conformance tests are.
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from viac_bench_tasks._builders import robotics_env

from viac_bench.core import registry

SPECS, _ = registry.task_index()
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
    env = spec.make(0)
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
    spec.make(0).close()
    assert sorted(p.name for p in temp_folder.iterdir()) == left


def test_a_failed_maze_build_leaves_nothing_and_restores_the_temp_folder(temp_folder: Path) -> None:
    spec = SPECS["robotics/AntMaze_UMaze-v1"]
    # The maze file is written before the ant is built, which rejects the unknown argument.
    broken = dataclasses.replace(spec, kwargs={**spec.kwargs, "not_an_ant_argument": 1})
    with pytest.raises(TypeError, match="not_an_ant_argument"):
        broken.make(0)
    assert list(temp_folder.iterdir()) == []
    assert tempfile.tempdir == str(temp_folder)
