"""`sparse`: sparse-reward, goal-conditioned and long-horizon tasks from Gymnasium-Robotics.

The paper's reviewers asked how VIAC fares here. Every task is scored by its success rate (success at any
step of an evaluation episode), normalized in [0, 1] by definition.

- Fetch (FetchReach/Push/Slide/PickAndPlace-v4) and HandReach-v3: 50-step episodes, reward -1 until the goal
  is reached, success = `info["is_success"]`; goal-conditioned (observation + desired goal; HER applies).
- PointMaze_UMaze-v3, PointMaze_Medium-v3, AntMaze_UMaze-v5: reward 1 at the goal,
  success = `info["success"]`.
  These run with `continuing_task=False`: an episode *terminates* on reaching the goal. Reaching the goal is
  then an absorbing state (the critic does not bootstrap past it), the return equals success, and success at
  any step is well defined. Fixed for version 1 of these tasks; changing it means a new version.
- Adroit (AdroitHand{Door,Hammer,Pen,Relocate}Sparse-v1): 200-step episodes, success = `info["success"]`;
  not goal-conditioned.

Hindsight relabeling: every goal-conditioned task (Fetch, mazes, HandReach) runs with HER `future:k=4` by
default (the paper's best strategy and ratio, Andrychowicz et al. 2017, arXiv 1707.01495), which
`viac-bench run --her` overrides (`--her none`: off); the leaderboard labels those rows `AGENT/her`. Without
relabeling, TD3 and SAC score zero on most of these tasks. The mazes carry the `terminates-on-success` tag,
so a relabeled transition is terminal when it reaches its new goal (`viac_bench.learning.her`).

Observation normalization: the suite's comparison (every preset's, when no agents are named) runs each
default agent with `normalize_obs=true`, running mean and std per entry of observation and goal, clipped, as
OpenAI baselines' HER does on Fetch and the hand (`viac_bench.learning.normalization`; docs/fidelity.md). An
agent
spec is the campaign's, not a task's, so the mazes and Adroit of a campaign over the whole suite get it too.
Named agents (`--agents`, an experiment file's `agents`) keep their own setting, so the published boards,
which name theirs, plan what their stores hold.

Budgets (`paper`): no standard single-worker budget exists for these tasks; chosen here at the scale where
HER-based off-policy agents are reported to learn them (Plappert et al. 2018, arXiv 1802.09464): 1M env
steps (FetchReach and HandReach: 50k and 500k), an evaluation every 10000 steps over 20 episodes, 10 seeds.
"""

from __future__ import annotations

from collections.abc import Mapping

from viac_bench.contracts import (
    DEFAULT_AGENTS,
    GOAL_CONDITIONED,
    SPARSE,
    SUCCESS_RATE,
    TERMINATES_ON_SUCCESS,
    Budget,
    Suite,
    TaskSpec,
)
from viac_bench_tasks._builders import robotics_env

_REQ = ("gymnasium_robotics",)
_INSTALL = "pip install 'viac-bench-tasks[robotics]'"
#: The hindsight relabeling of every goal-conditioned task of the suite, unless `--her` overrides it.
HER_DEFAULT = "future:k=4"


def _normalized(agent: str) -> str:
    """`agent` (ALGORITHM[:OPTIONS][+OPERATOR...]) with `normalize_obs=true` among its algorithm's options."""
    algo, plus, rest = agent.partition("+")
    return f"{algo}{',' if ':' in algo else ':'}normalize_obs=true{plus}{rest}"


#: The default comparison with observations normalized (the module docstring).
COMPARISON = tuple(_normalized(a) for a in DEFAULT_AGENTS)


def _task(
    name: str,
    upstream: str,
    horizon: int,
    success_key: str,
    tags: frozenset[str],
    kwargs: Mapping[str, object] | None = None,
    **budgets: Budget,
) -> TaskSpec:
    return TaskSpec(
        family="robotics",
        name=name,
        version=1,
        upstream_id=upstream,
        builder=robotics_env,
        horizon=horizon,
        normalizer=SUCCESS_RATE,
        kwargs=kwargs or {},
        success_key=success_key,
        metric="success",
        tags=tags | {SPARSE},
        requires=_REQ,
        install=_INSTALL,
        budgets=budgets,
        her=HER_DEFAULT if GOAL_CONDITIONED in tags else None,
    )


_GOAL = frozenset({GOAL_CONDITIONED})
_MAZE = frozenset({GOAL_CONDITIONED, TERMINATES_ON_SUCCESS, "long-horizon"})
_SPARSE_REWARD = {"reward_type": "sparse"}
_MAZE_KW = {"reward_type": "sparse", "continuing_task": False}

TASKS = (
    _task(
        "FetchReach",
        "FetchReach-v4",
        50,
        "is_success",
        _GOAL,
        _SPARSE_REWARD,
        paper=Budget(50_000, 2_500, 20, 10),
        quick=Budget(5_000, 1_000, 10, 5, learning_starts=1_000),
    ),
    _task("FetchPush", "FetchPush-v4", 50, "is_success", _GOAL, _SPARSE_REWARD),
    _task("FetchSlide", "FetchSlide-v4", 50, "is_success", _GOAL, _SPARSE_REWARD),
    _task("FetchPickAndPlace", "FetchPickAndPlace-v4", 50, "is_success", _GOAL, _SPARSE_REWARD),
    _task("PointMaze_UMaze", "PointMaze_UMaze-v3", 300, "success", _MAZE, _MAZE_KW),
    _task("PointMaze_Medium", "PointMaze_Medium-v3", 600, "success", _MAZE, _MAZE_KW),
    _task("AntMaze_UMaze", "AntMaze_UMaze-v5", 700, "success", _MAZE, _MAZE_KW),
    _task("AdroitHandDoor", "AdroitHandDoorSparse-v1", 200, "success", frozenset()),
    _task("AdroitHandHammer", "AdroitHandHammerSparse-v1", 200, "success", frozenset()),
    _task("AdroitHandPen", "AdroitHandPenSparse-v1", 200, "success", frozenset()),
    _task("AdroitHandRelocate", "AdroitHandRelocateSparse-v1", 200, "success", frozenset()),
    _task(
        "HandReach",
        "HandReach-v3",
        50,
        "is_success",
        _GOAL,
        _SPARSE_REWARD,
        paper=Budget(500_000, 10_000, 20, 10),
        quick=Budget(50_000, 5_000, 10, 5),
    ),
)

SUITE = Suite(
    name="sparse",
    description="Sparse-reward, goal-conditioned, long-horizon tasks (Fetch, mazes, Adroit, Shadow hand)",
    tasks=TASKS,
    presets={
        "paper": Budget(1_000_000, 10_000, 20, 10),
        "quick": Budget(100_000, 10_000, 10, 5),
        "smoke": Budget(2_000, 1_000, 2, 2, learning_starts=500),
    },
    presets_source="chosen here (no standard exists); scale of Plappert et al. 2018 (arXiv 1802.09464)",
    default_agents=COMPARISON,
    tags=frozenset({SPARSE}),
)
