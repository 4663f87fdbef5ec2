"""`classic`: small Gymnasium control tasks. The fast suite for smoke runs and tests.

Budgets (`paper`): Pendulum-v1 20k and MountainCarContinuous-v0 300k env steps, as in rl-baselines3-zoo's
TD3 hyperparameters (hyperparams/td3.yml); InvertedPendulum-v5 and InvertedDoublePendulum-v5 1M env steps
with an evaluation every 5000 steps over 10 episodes, the TD3 paper's protocol (Fujimoto et al. 2018, which
includes both tasks). `quick` is a tenth of that, except Pendulum-v1, whose 20k is already small: a tenth
(2k) ends before learning starts, so its quick budget is 10k.
"""

from __future__ import annotations

from viac_bench.contracts import Budget, Normalizer, Suite, TaskSpec
from viac_bench_tasks._builders import gym_env

# low: mean return of the uniform random policy over 100 episodes, measured by
# benchmarks/random_scores.py; high: the task's best possible return or Gymnasium's reward_threshold.
_RANDOM = "low: uniform random policy, benchmarks/random_scores.py (100 episodes)"


def _task(name: str, upstream: str, horizon: int, norm: Normalizer, **budgets: Budget) -> TaskSpec:
    return TaskSpec(
        family="classic",
        name=name,
        version=1,
        upstream_id=upstream,
        builder=gym_env,
        horizon=horizon,
        normalizer=norm,
        requires=("gymnasium", "mujoco") if upstream.startswith("Inverted") else ("gymnasium",),
        budgets=budgets,
    )


TASKS = (
    _task(
        "Pendulum",
        "Pendulum-v1",
        200,
        Normalizer(-1233.66, 0.0, f"{_RANDOM}; high: 0, the largest per-step reward"),
        paper=Budget(20_000, 1_000, 10, 10, learning_starts=10_000),
        quick=Budget(10_000, 1_000, 5, 5, learning_starts=1_000),
    ),
    _task(
        "MountainCarContinuous",
        "MountainCarContinuous-v0",
        999,
        Normalizer(-33.25, 90.0, f"{_RANDOM}; high: Gymnasium's reward_threshold (90)"),
        paper=Budget(300_000, 5_000, 10, 10),
        quick=Budget(30_000, 2_500, 5, 5, learning_starts=1_000),
    ),
    _task(
        "InvertedPendulum",
        "InvertedPendulum-v5",
        1000,
        Normalizer(5.35, 1000.0, f"{_RANDOM}; high: 1000, the horizon (reward 1 per step)"),
    ),
    _task(
        "InvertedDoublePendulum",
        "InvertedDoublePendulum-v5",
        1000,
        Normalizer(48.58, 9100.0, f"{_RANDOM}; high: Gymnasium's reward_threshold (9100)"),
    ),
)

SUITE = Suite(
    name="classic",
    description="Gymnasium classic control and inverted pendulums: fast, for smoke runs and tests",
    tasks=TASKS,
    presets={
        "paper": Budget(1_000_000, 5_000, 10, 10),
        "quick": Budget(100_000, 5_000, 5, 5, learning_starts=1_000),
        "smoke": Budget(2_000, 1_000, 2, 2, learning_starts=500),
    },
    presets_source=(
        "rl-baselines3-zoo td3.yml (Pendulum, MountainCarContinuous); Fujimoto et al. 2018 (pendulums)"
    ),
)
