"""`multiagent`: PettingZoo parallel envs with continuous actions, as multi-agent tasks.

Each task declares its team reward (`TaskSpec.team_reward`, here the mean over the agents that acted in a
step: the reward every agent shares in multiwalker, and on the MPE tasks the scale of the normalizers
below) and comes in two forms of the same upstream env: the multi-agent task interface
(`make_multiagent_env`, `viac_bench.envs.multiagent.MultiAgentTaskEnv`: one observation and one action
per
agent, masks for agents that leave), for decentralized actors and centralized critics; and one centralized
controller (`make_env`, `viac_bench.envs.multiagent.CentralizedParallelEnv`: observations and actions
concatenated in agent order, the team reward, the episode ending when any agent's does), under which the
single-agent algorithms run as the baseline.

Tasks: SISL multiwalker_v9 (3 walkers carrying a package; upstream's `shared_reward`: every walker gets the
walkers' mean reward; a walker falling ends the episode for all, terminated) and MPE (from mpe2, continuous
actions, 25-step episodes that end truncated) simple_spread_v3 (3 agents cover 3 landmarks),
simple_speaker_listener_v4 (a speaker that only talks and a listener that only moves: their observation and
action sizes differ) and simple_reference_v3 (2 agents that talk and move, each told where the other must
go). SISL waterworld_v4 is left out on purpose: its pymunk physics is not reproducible from the seed within
one process, which breaks the seeding contract. `benchmarks/waterworld_seeding.py` (results in
benchmarks/results/waterworld_seeding.md): one env reset with seeds 0-9 twice, every reset seeded, under the
same actions gave 9 of 10 equal episode returns (seed 7: -110.35, then -120.35); a fresh env reset once with
seed 0 and run for 30 episodes, twice, gave equal returns up to episode 5 only (means -93.71 and -98.82).

Normalizers: low = the uniform random policy of the centralized controller measured by
benchmarks/random_scores.py (the team's mean reward summed over an episode); no published reference
return exists for these tasks at this reward scale, so high is a provisional value chosen here (a change
would be a new spec version). Budgets (`paper`): chosen here, 1M env steps (the 25-step MPE tasks: 200k).
"""

from __future__ import annotations

from viac_bench.contracts import MULTIAGENT, Budget, Normalizer, Suite, TaskSpec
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
        team_reward="mean",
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
    _mpe("simple_reference", "mpe2.simple_reference_v3", -26.72),
)

COMPARISON = ("matd3", "matd3+expectile", "matd3+bon:n=16", "masac", "itd3", "td3")
"""The suite's comparison: the team learners (matd3 and its value-improved variants; bon at n=16, since a
team's joint action makes each of its n candidates a critic pass over the whole team), masac, the
independent learners (itd3) and the centralized controller (td3) as the single-agent baseline."""

SUITE = Suite(
    name="multiagent",
    description="PettingZoo multi-agent tasks (multiwalker, MPE spread, speaker-listener, reference)",
    tasks=TASKS,
    presets={
        "paper": Budget(1_000_000, 10_000, 10, 10),
        "quick": Budget(100_000, 10_000, 5, 5),
        "smoke": Budget(2_000, 1_000, 1, 2, learning_starts=500),
    },
    presets_source="chosen here: no standard single-controller budget exists for these tasks",
    default_agents=COMPARISON,
    tags=frozenset({MULTIAGENT}),
)
