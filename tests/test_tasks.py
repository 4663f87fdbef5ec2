"""Every registered task keeps the task interface; the conformance check itself catches broken tasks."""

from __future__ import annotations

import dataclasses
import pickle
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from viac_bench_tasks._builders import gym_env

from viac_bench.contracts import Normalizer, TaskSpec
from viac_bench.core import registry
from viac_bench.testing import ConformanceError, check_suite, check_task

SPECS, OWNERS = registry.task_index()
HEAVY_FAMILIES = {"metaworld"}  # about 4 s per task (MT1 builds 50 goal variations at every make)


def _param(tid: str) -> Any:
    marks = [pytest.mark.heavy, pytest.mark.slow] if SPECS[tid].family in HEAVY_FAMILIES else []
    return pytest.param(tid, marks=marks, id=tid)


@pytest.mark.parametrize("task_id", [_param(t) for t in SPECS])
def test_every_registered_task_conforms(task_id: str) -> None:
    check_task(SPECS[task_id], seed=0, steps=50, compare=20)


def test_suites_have_the_promised_tasks() -> None:
    dmc = {t.name for t in registry.get_suite("dmc").tasks}
    assert dmc == {
        "hopper-stand",
        "hopper-hop",
        "humanoid-stand",
        "humanoid-walk",
        "humanoid-run",
        "fish-swim",
        "acrobot-swingup",
        "quadruped-walk",
        "quadruped-run",
        "walker-walk",
        "walker-run",
        "cheetah-run",
    }
    assert len(registry.get_suite("sparse").tasks) >= 12
    assert len(registry.get_suite("metaworld").tasks) == 10


def test_dmc_paper_compares_the_agents_of_the_papers_table_and_the_rest_the_default() -> None:
    """`dmc`'s `paper` preset runs what produced the paper's table: the public code's best-of-64 (re-noised,
    `vi-td3-bon`) where the default comparison has the definition; `--agents` still replaces it, and every
    other suite and preset compares its `default_agents`."""
    from viac_bench.cli import run as cli_run
    from viac_bench.cli.main import build_parser
    from viac_bench.contracts import DEFAULT_AGENTS
    from viac_bench.core import agentspec

    def planned(*argv: str) -> list[str]:
        args = build_parser().parse_args(["run", *argv])
        cli_run.resolve_args(args)  # the defaults of flags left out, as `viac-bench run` fills them
        return [a.canonical for a in cli_run.make_plan(args).agents]

    default = [agentspec.canonical(a) for a in DEFAULT_AGENTS]
    assert "td3+bon" in default
    assert planned("--suite", "dmc") == [("td3+bon:resample=true" if a == "td3+bon" else a) for a in default]
    assert planned("--suite", "dmc", "--preset", "quick") == default
    assert planned("--suite", "dmc", "--agents", "td3+bon:n=64") == ["td3+bon"]
    for name in registry.suites.names():
        suite = registry.get_suite(name)
        for preset in suite.presets:
            if (name, preset) != ("dmc", "paper"):
                assert suite.comparison(preset) == suite.default_agents, (name, preset)
    dmc = registry.get_suite("dmc")
    assert pickle.loads(pickle.dumps(dmc)).comparison("paper") == dmc.comparison("paper")


def test_a_suite_checks_its_per_preset_comparisons() -> None:
    classic = registry.get_suite("classic")
    with pytest.raises(ValueError, match="undeclared presets"):
        dataclasses.replace(classic, preset_agents={"huge": ("td3",)})
    broken = dataclasses.replace(
        classic, tasks=classic.tasks[:1], preset_agents={"quick": ("td3", "td3+bonn")}
    )
    with pytest.raises(ConformanceError, match=r"preset 'quick' agent 'td3\+bonn'"):
        check_suite(broken, seed=0, steps=20, compare=5)


@pytest.mark.parametrize("suite_name", registry.suites.names())
def test_every_suite_declares_budgets_and_normalizers(suite_name: str) -> None:
    suite = registry.get_suite(suite_name)
    for task in suite.tasks:
        paper, quick, smoke = (suite.budget(p, task) for p in ("paper", "quick", "smoke"))
        assert smoke.steps <= 10_000, "smoke must stay a few thousand steps"
        assert quick.steps <= paper.steps
        assert task.normalizer.source
        if task.metric == "success":
            assert (task.normalizer.low, task.normalizer.high) == (0.0, 1.0)
    assert suite.presets_source


@pytest.mark.parametrize(
    "task_id", [t for t, s in SPECS.items() if s.family in ("dmc", "robotics", "metaworld")]
)
def test_declared_horizon_matches_upstream(task_id: str) -> None:
    spec = SPECS[task_id]
    if spec.family == "dmc":
        assert spec.horizon == 1000  # dm_control's 20 s at 0.02 s per control step, no action repeat
        return
    if spec.family == "metaworld":
        assert spec.horizon == 500
        return
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    assert gym.spec(spec.upstream_id).max_episode_steps == spec.horizon


def test_specs_pickle_for_workers() -> None:
    for spec in SPECS.values():
        clone = pickle.loads(pickle.dumps(spec))
        assert clone == spec and clone.id == spec.id
    suite = pickle.loads(pickle.dumps(registry.get_suite("sparse")))
    assert suite == registry.get_suite("sparse")


# --- the check can fail: broken tasks are caught ------------------------------------------------------


class _IgnoresSeeds(gym.Wrapper):
    """A broken env: every reset draws a fresh seed, whatever it is given."""

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        return self.env.reset(seed=int(np.random.SeedSequence().generate_state(1)[0]), options=options)


def _unseeded_pendulum(spec: TaskSpec, seed: int) -> gym.Env:
    return _IgnoresSeeds(gym_env(spec, seed))


def _long_pendulum(spec: TaskSpec, seed: int) -> gym.Env:
    return gym.make("Pendulum-v1", max_episode_steps=spec.horizon + 10, disable_env_checker=True)


def _short_pendulum(spec: TaskSpec, seed: int) -> gym.Env:
    return gym.make("Pendulum-v1", max_episode_steps=spec.horizon - 10, disable_env_checker=True)


def _broken(builder: Any, **kw: Any) -> TaskSpec:
    return TaskSpec(
        family="test",
        name="Pendulum",
        version=1,
        upstream_id="Pendulum-v1",
        builder=builder,
        horizon=kw.pop("horizon", 200),
        normalizer=Normalizer(-1.0, 0.0, "test"),
        **kw,
    )


def test_check_catches_an_env_that_ignores_its_seed() -> None:
    with pytest.raises(ConformanceError, match="seed 0 twice gave different observations"):
        check_task(_broken(_unseeded_pendulum))


@pytest.mark.parametrize(
    ("builder", "message"),
    [
        (_long_pendulum, "no episode end within the declared horizon 200"),
        (_short_pendulum, "truncated at step 190, but the declared horizon is 200"),
    ],
)
def test_check_catches_a_wrong_horizon(builder: Any, message: str) -> None:
    with pytest.raises(ConformanceError, match=message):
        check_task(_broken(builder))


def test_check_catches_a_missing_success_signal() -> None:
    with pytest.raises(
        ConformanceError, match="declares success key 'is_success', but the env's step info lacks it"
    ):
        check_task(_broken(gym_env, success_key="is_success"), horizon=False)


# --- a quiet run: upstream notices only where they apply ------------------------------------------------


def _stderr_of(code: str) -> str:
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return proc.stderr


@pytest.mark.heavy
@pytest.mark.slow
def test_the_dense_adroit_notice_shows_only_for_a_task_it_concerns() -> None:
    """gymnasium-robotics 1.4.2 prints, on import, that the Dense Adroit envs' rewards changed without a
    version bump; the sparse suite (FetchReach, the Sparse Adroit variants) is not concerned."""
    notice = "AdroitHandDoorDense-v1 environment's reward functions were updated"
    made = "from viac_bench.core import registry; from viac_bench.envs import make_env; "
    made += "make_env(registry.get_task({!r}), 0)"
    assert notice not in _stderr_of(made.format("robotics/FetchReach-v1"))
    assert notice not in _stderr_of(made.format("robotics/AdroitHandDoor-v1"))
    dense = (
        "import dataclasses; from viac_bench.core import registry; from viac_bench.envs import make_env;"
        "t = registry.get_task('robotics/AdroitHandDoor-v1');"
        "make_env(dataclasses.replace(t, upstream_id='AdroitHandDoor-v1'), 0)"
    )
    assert _stderr_of(dense).count(notice) == 1  # AdroitHandDoor-v1 is the dense variant
