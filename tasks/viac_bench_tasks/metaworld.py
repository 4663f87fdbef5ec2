"""`metaworld`: the ten MT10 tasks, each as a single-task Meta-World v3 env (MT1, 500-step episodes).

Each reset draws one of the task's 50 goal variations (Meta-World's MT1 protocol); the make seed fixes the 50
variations (it goes to `gymnasium.make`), and a seed given to `reset` fixes the episode's variation and start.
Version 2: version 1 ignored reset seeds (Meta-World does), so its evaluation episodes drew their variations
from the generator's history instead of their own seeds. Scored by success rate: `info["success"]` at any
step of an episode. Episodes never terminate on success during training (Meta-World's default).
Budgets (`paper`): 1M env steps per task, an evaluation every 10000 steps over 10 episodes, 10 seeds; chosen
here (Meta-World's own paper trains MT10 jointly), at the scale of single-task results in its literature.
"""

from __future__ import annotations

from viac_bench.contracts import SUCCESS_RATE, Budget, Suite, TaskSpec
from viac_bench_tasks._builders import metaworld_env

MT10 = (
    "reach",
    "push",
    "pick-place",
    "door-open",
    "drawer-open",
    "drawer-close",
    "button-press-topdown",
    "peg-insert-side",
    "window-open",
    "window-close",
)

TASKS = tuple(
    TaskSpec(
        family="metaworld",
        name=name,
        version=2,
        upstream_id=f"{name}-v3",
        builder=metaworld_env,
        horizon=500,
        normalizer=SUCCESS_RATE,
        success_key="success",
        metric="success",
        requires=("metaworld",),
        install="pip install 'viac-bench-tasks[metaworld]'",
        description="Meta-World MT1 env `Meta-World/MT1` with env_name given by upstream_id",
    )
    for name in MT10
)

SUITE = Suite(
    name="metaworld",
    description="Meta-World MT10 tasks, each as a single-task v3 env (success rate)",
    tasks=TASKS,
    presets={
        "paper": Budget(1_000_000, 10_000, 10, 10),
        "quick": Budget(100_000, 10_000, 10, 5),
        "smoke": Budget(2_000, 1_000, 1, 2, learning_starts=500),
    },
    presets_source="chosen here: 1M steps per task, the scale of single-task Meta-World results",
)
