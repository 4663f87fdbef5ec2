"""`multiagent`: PettingZoo parallel envs with continuous actions, under one centralized controller.

The single-agent algorithms control every agent at once (`viac_bench_tasks._wrappers.CentralizedParallelEnv`):
observations and actions concatenated in agent order, reward = mean over agents, the episode ends when any
agent's does. Tasks: SISL multiwalker_v9 (3 walkers carrying a package; shared reward, ends when one falls)
and MPE simple_spread_v3 and simple_speaker_listener_v4 with continuous actions (from mpe2). SISL
waterworld_v4 is left out on purpose: its pymunk physics is not reproducible from the seed within one
process (the same seeded 30-episode rollout gave -104.5, then -101.5, measured here), which breaks the
seeding contract.

Normalizers: low = the uniform random policy measured by benchmarks/random_scores.py; no published reference
return exists for these centralized variants, so high is a provisional value chosen here (a change would be
a new spec version). Budgets (`paper`): chosen here, 1M env steps (the 25-step MPE tasks: 200k).
"""

from __future__ import annotations

from viac_bench.api import MULTIAGENT, Budget, Normalizer, Suite, TaskSpec
from viac_bench_tasks._builders import pettingzoo_env

_SOURCE = (
    "low: uniform random policy, benchmarks/random_scores.py (100 episodes); high: provisional, chosen here"
)


def _task(
    name: str,
    module: str,
    horizon: int,
    low: float,
    high: float,
    requires: tuple[str, ...],
    kwargs: dict[str, object] | None = None,
    **budgets: Budget,
) -> TaskSpec:
    return TaskSpec(
        family="pettingzoo",
        name=name,
        version=1,
        upstream_id=module,
        builder=pettingzoo_env,
        horizon=horizon,
        normalizer=Normalizer(low, high, _SOURCE),
        kwargs=kwargs or {},
        tags=frozenset({MULTIAGENT}),
        requires=requires,
        install="pip install 'viac-bench-tasks[multiagent]'",
        budgets=budgets,
    )


def _mpe(name: str, module: str, low: float) -> TaskSpec:
    """An MPE task (25-step episodes) with continuous actions; their short episodes get smaller budgets."""
    return _task(
        name,
        module,
        25,
        low,
        -10.0,
        ("mpe2",),
        {"continuous_actions": True},
        paper=Budget(200_000, 5_000, 20, 10),
        quick=Budget(20_000, 2_000, 10, 5, learning_starts=1_000),
    )


TASKS = (
    _task("multiwalker", "pettingzoo.sisl.multiwalker_v9", 500, -99.48, 100.0, ("pettingzoo", "Box2D")),
    _mpe("simple_spread", "mpe2.simple_spread_v3", -25.50),
    _mpe("simple_speaker_listener", "mpe2.simple_speaker_listener_v4", -36.77),
)

SUITE = Suite(
    name="multiagent",
    description="PettingZoo tasks under one centralized controller (multiwalker, MPE spread and speaker)",
    tasks=TASKS,
    presets={
        "paper": Budget(1_000_000, 10_000, 10, 10),
        "quick": Budget(100_000, 10_000, 5, 5),
        "smoke": Budget(2_000, 1_000, 1, 2, learning_starts=500),
    },
    presets_source="chosen here: no standard single-controller budget exists for these tasks",
    tags=frozenset({MULTIAGENT}),
)
