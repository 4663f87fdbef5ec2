"""`mujoco`: Gymnasium's MuJoCo locomotion tasks (v5).

Budgets (`paper`): 1M env steps, an evaluation every 5000 steps over 10 episodes, 10 seeds: the TD3 paper's
protocol (Fujimoto et al. 2018). Normalizers: D4RL's reference scores (Fu et al. 2020, d4rl/infos.py
REF_MIN_SCORE = random policy, REF_MAX_SCORE = expert), measured on the v2 envs, whose dynamics and rewards
v5 keeps; Humanoid has no D4RL reference, so its low is the random policy measured here and its high a round
6000 chosen here (near published SAC results; not a standard).
"""

from __future__ import annotations

from viac_bench.contracts import Budget, Normalizer, Suite, TaskSpec
from viac_bench_tasks._builders import gym_env

_D4RL = "D4RL REF_MIN_SCORE/REF_MAX_SCORE (Fu et al. 2020), measured on v2"


def _task(name: str, low: float, high: float, source: str = _D4RL) -> TaskSpec:
    return TaskSpec(
        family="mujoco",
        name=name,
        version=1,
        upstream_id=f"{name}-v5",
        builder=gym_env,
        horizon=1000,
        normalizer=Normalizer(low, high, source),
        requires=("gymnasium", "mujoco"),
        install="pip install 'viac-bench-tasks'",
    )


TASKS = (
    _task("HalfCheetah", -280.178953, 12135.0),
    _task("Hopper", -20.272305, 3234.3),
    _task("Walker2d", 1.629008, 4592.3),
    _task("Ant", -325.6, 3879.7),
    _task(
        "Humanoid",
        110.84,
        6000.0,
        "low: uniform random policy, benchmarks/random_scores.py (100 episodes); high: 6000, chosen here",
    ),
)

SUITE = Suite(
    name="mujoco",
    description="Gymnasium MuJoCo locomotion (v5): HalfCheetah, Hopper, Walker2d, Ant, Humanoid",
    tasks=TASKS,
    presets={
        "paper": Budget(1_000_000, 5_000, 10, 10),
        "quick": Budget(100_000, 5_000, 5, 5),
        "smoke": Budget(2_000, 1_000, 1, 2, learning_starts=500),
    },
    presets_source="Fujimoto et al. 2018 (TD3): 1M steps, evaluation every 5000 steps over 10 episodes",
)
