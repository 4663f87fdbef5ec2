"""Every registered task as a Gymnasium id, for code that does not use viac-bench's runner (SB3, CleanRL).

    import gymnasium as gym
    import viac_bench.core.gym_ids  # registers every installed suite's tasks (as gym.register_envs would)

    env = gym.make("viac_bench/dmc-cheetah-run-v1")
    obs, info = env.reset(seed=0)
    env = gym.make("viac_bench/robotics-FetchReach-v1", goal_env=True)  # Dict observation, compute_reward

Task `family/name-vN` is `viac_bench/family-name-vN`. `gymnasium.make` of it gives the env the runner trains
on (`make_env`, `viac_bench.envs.TaskEnv`: flat float32 observations, actions in [-1, 1],
`terminated`/`truncated` apart, `info["success"]`) itself, without Gymnasium's checker and order wrappers.
Keywords: `seed` (the make seed: the first reset and the spaces; default None, unseeded), `goal_env=True`
(goal-conditioned tasks in their Dict form, `viac_bench.envs.GoalTaskEnv`).

Tasks are found through `viac_bench.core.registry` only, so a third party's installed suite gets its ids too;
importing this module registers what is installed, `register()` again picks up suites registered since (at
run time). Registering twice is harmless (an id already registered for the same task is left alone).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from viac_bench.contracts.errors import DuplicateNameError
from viac_bench.core import registry
from viac_bench.envs import make_env

if TYPE_CHECKING:
    import gymnasium

    from viac_bench.contracts import TaskSpec

NAMESPACE = "viac_bench"
ENTRY_POINT = "viac_bench.core.gym_ids:make"


def gym_id(task: TaskSpec) -> str:
    """The Gymnasium id of `task`: `dmc/cheetah-run-v1` -> `viac_bench/dmc-cheetah-run-v1`."""
    return f"{NAMESPACE}/{task.family}-{task.name}-v{task.version}"


def register() -> list[str]:
    """Register every task of every suite that loads with Gymnasium; returns their ids, sorted.

    A suite that fails to load is left out (`viac-bench list suites` reports it). Two tasks that would get
    one id, or an id Gymnasium already holds for something else, raise `DuplicateNameError` naming both.
    """
    # lazy: gymnasium, imported only when an env is made
    import gymnasium as gym

    specs, _ = registry.task_index()
    mine: dict[str, str] = {}
    for task_id, spec in specs.items():
        gid = gym_id(spec)
        if gid in mine:
            raise DuplicateNameError(
                f"tasks {mine[gid]!r} and {task_id!r} both map to the Gymnasium id {gid!r}"
            )
        mine[gid] = task_id
        held = gym.registry.get(gid)
        if held is not None:
            if held.entry_point == ENTRY_POINT and held.kwargs.get("task") == task_id:
                continue
            raise DuplicateNameError(
                f"Gymnasium id {gid!r} (task {task_id}) is already registered to {held.entry_point} "
                f"with {held.kwargs}"
            )
        # No checker or order wrapper around it: `gymnasium.make` gives the task's env itself, which passes
        # Gymnasium's and SB3's checkers (tests/test_gym_ids.py), and whose methods (the Dict form's
        # `compute_reward`) are then reachable as SB3 expects.
        gym.register(
            gid,
            entry_point=ENTRY_POINT,
            kwargs={"task": task_id},
            disable_env_checker=True,
            order_enforce=False,
        )
    return sorted(mine)


def make(task: str, seed: int | None = None, goal_env: bool = False) -> gymnasium.Env:
    """The entry point of every id: `make_env(TaskSpec, seed, goal_env)` of the task with full id `task`."""
    spec: Any = registry.get_task(task)
    return make_env(spec, seed, goal_env=goal_env)


register()
