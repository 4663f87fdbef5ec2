"""`delayed`: Gymnasium tasks whose rewards are withheld and paid every D steps (D=10) and at episode end.

Reviewers of the VIAC paper asked how value-improvement operators fare when credit assignment is hard; a
delayed reward makes it hard without changing the task's optimum or its episode length. Each task is the
`classic` suite's task of the same name (same upstream env, horizon and budgets) under
`delayed_reward.DelayedReward`.

Normalizers are the undelayed tasks' (viac-bench-tasks, `classic`): the wrapper pays out every reward
withheld at the latest at the episode's end, so an episode's return, the score the leaderboard normalizes,
is the same number as without the delay. Budgets: the classic suite's, chosen here for the same reason (the
episodes are as long; only the credit comes later).

Versioning: the delay is part of what a task means, so it is in the task's kwargs (`delay`, consumed by the
builder, the other kwargs go upstream) and any change of it, of the wrapper or of the upstream env bumps
the task's version (`delayed/Pendulum-v2`), so stored results never mix two meanings of one id.

Only `viac_bench.contracts` is imported here; gymnasium and MuJoCo are imported when an env is made.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from viac_bench.contracts import Budget, Normalizer, Suite, TaskSpec

if TYPE_CHECKING:
    import gymnasium

#: Steps between payments (and at every episode's end).
DELAY = 10

_SAME = "the undelayed task's (classic suite): the delay leaves an episode's return unchanged"


def delayed_env(spec: TaskSpec, seed: int) -> gymnasium.Env:
    """The upstream Gymnasium env with the spec's horizon as its time limit, under `DelayedReward`."""
    import gymnasium as gym

    from viac_bench_example.delayed_reward import DelayedReward

    kwargs = dict(spec.kwargs)
    delay = int(kwargs.pop("delay"))
    env = gym.make(spec.upstream_id, max_episode_steps=spec.horizon, disable_env_checker=True, **kwargs)
    return DelayedReward(env, delay)


def _task(name: str, upstream: str, horizon: int, norm: Normalizer, **budgets: Budget) -> TaskSpec:
    return TaskSpec(
        family="delayed",
        name=name,
        version=1,
        upstream_id=upstream,
        builder=delayed_env,
        horizon=horizon,
        normalizer=norm,
        kwargs={"delay": DELAY},
        requires=("gymnasium", "mujoco") if upstream.startswith("Inverted") else ("gymnasium",),
        install="pip install 'viac-bench-example-plugin[mujoco]'" if upstream.startswith("Inverted") else "",
        tags=frozenset({"delayed-reward"}),
        budgets=budgets,
        description=f"{upstream}, rewards paid every {DELAY} steps and at episode end",
    )


TASKS = (
    _task(
        "Pendulum",
        "Pendulum-v1",
        200,
        Normalizer(-1233.66, 0.0, _SAME),
        paper=Budget(20_000, 1_000, 10, 10, learning_starts=10_000),
        quick=Budget(10_000, 1_000, 5, 5, learning_starts=1_000),
    ),
    _task("InvertedPendulum", "InvertedPendulum-v5", 1000, Normalizer(5.35, 1000.0, _SAME)),
)

SUITE = Suite(
    name="delayed",
    description=f"Pendulum and InvertedPendulum with rewards paid every {DELAY} steps (example plugin)",
    tasks=TASKS,
    presets={
        "paper": Budget(1_000_000, 5_000, 10, 10),
        "quick": Budget(100_000, 5_000, 5, 5, learning_starts=1_000),
        "smoke": Budget(2_000, 1_000, 2, 2, learning_starts=500),
    },
    presets_source="chosen here: the classic suite's budgets for the same tasks (same episode lengths)",
    default_agents=("td3", "td3+softmax", "td3+bon:n=16", "ddpg", "ddpg+softmax"),
)
