"""`dmc`: the paper's 12 DeepMind Control tasks, `dmc-easy`: five quicker ones, and `dmc-planet`: the six
tasks of the PlaNet benchmark. Through shimmy.

No action repeat; 1000-step episodes that always end in truncation (the dm_control time limit bootstraps:
its discount at the last step is 1). Normalizer [0, 1000]: every DMC reward lies in [0, 1] per step (Tassa
et al. 2018). Budgets (`paper`): 3M env steps, an evaluation every 5000 steps, 20 seeds, as in the VIAC
paper (Oren et al., arXiv 2406.01423) and its code; 10 evaluation episodes; learning starts at 10,000 env
steps (the agents' default: the paper's and its README's commands; the code's scripts default to 5,000).

The `paper` preset's comparison is the one that produced the paper's table, so its best-of-n is the public
code's variant `vi-td3-bon` (= `td3+bon:n=64,resample=true`; the leaderboard marks it "paper code"); the other
presets compare the definitions (`viac_bench.contracts.DEFAULT_AGENTS`). docs/fidelity.md has the differences.
"""

from __future__ import annotations

from viac_bench.contracts import Budget, Normalizer, Suite, TaskSpec
from viac_bench_tasks._builders import dmc_env

_NORM = Normalizer(0.0, 1000.0, "DMC: per-step reward in [0, 1] over 1000 steps (Tassa et al. 2018)")


def _task(name: str) -> TaskSpec:
    return TaskSpec(
        family="dmc",
        name=name,
        version=1,
        upstream_id=f"dm_control/{name}-v0",
        builder=dmc_env,
        horizon=1000,
        normalizer=_NORM,
        requires=("dm_control", "shimmy"),
        install="pip install 'viac-bench-tasks[dmc]'",
    )


PAPER_TASKS = tuple(
    _task(n)
    for n in (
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
    )
)
_CHEETAH = PAPER_TASKS[-1]
EASY_TASKS = tuple(
    _task(n) for n in ("cartpole-swingup", "reacher-easy", "ball_in_cup-catch", "finger-spin")
) + (_CHEETAH,)

_PRESETS = {
    "paper": Budget(3_000_000, 5_000, 10, 20),
    "quick": Budget(300_000, 10_000, 5, 5),
    "smoke": Budget(2_000, 1_000, 1, 2, learning_starts=500),
}
_SOURCE = "Oren et al. (arXiv 2406.01423) and its code: 3M steps, evaluation every 5000 steps, 20 seeds"
#: The paper's table as its public code ran it: TD3, VI-TD3 (expectile), the code's best-of-64, SAC, VI-SAC.
PAPER_COMPARISON = ("td3", "td3+expectile", "vi-td3-bon", "sac", "sac+expectile")

SUITE = Suite(
    name="dmc",
    description="DeepMind Control: the 12 tasks of the VIAC paper",
    tasks=PAPER_TASKS,
    presets=_PRESETS,
    presets_source=_SOURCE,
    preset_agents={"paper": PAPER_COMPARISON},
)

EASY_SUITE = Suite(
    name="dmc-easy",
    description="DeepMind Control: five tasks that learn quickly",
    tasks=EASY_TASKS,
    presets={
        "paper": Budget(500_000, 5_000, 10, 10),
        "quick": Budget(50_000, 5_000, 5, 5),
        "smoke": _PRESETS["smoke"],
    },
    presets_source="chosen here: a sixth of the paper's DMC budget, for a cheaper comparison",
)

#: The PlaNet benchmark's six tasks (Hafner et al. 2019, arXiv 1811.04551), on which CURL (arXiv 2004.04136),
#: SAC-AE (arXiv 1910.01741) and DrQ (arXiv 2004.13649) report returns at 100k and 500k env steps, state-based
#: SAC among them. Those tables step each task with an action repeat (2 to 8) and count env steps, not
#: agent steps; this suite has no action repeat (the VIAC paper's protocol), so its 100k is 100k decisions.
PLANET_TASKS = EASY_TASKS + tuple(t for t in PAPER_TASKS if t.name == "walker-walk")

PLANET_SUITE = Suite(
    name="dmc-planet",
    description="DeepMind Control: the PlaNet benchmark's six tasks (500k and 100k env steps)",
    tasks=PLANET_TASKS,
    presets={
        "paper": Budget(500_000, 5_000, 10, 10),
        "quick": Budget(100_000, 5_000, 10, 5),
        "smoke": _PRESETS["smoke"],
    },
    presets_source=(
        "the PlaNet benchmark's budgets as CURL and DrQ report them (500k and 100k env steps, 10 seeds); "
        "an evaluation every 5000 steps over 10 episodes, as the VIAC paper's"
    ),
)
