"""Building a task's env from its `TaskSpec`, in the forms the runner and other libraries use."""

from __future__ import annotations

from typing import TYPE_CHECKING

from viac_bench.contracts import GOAL_CONDITIONED, UsageError
from viac_bench.envs.adapters import GoalTaskEnv, TaskEnv
from viac_bench.envs.multiagent import CentralizedParallelEnv, MultiAgentTaskEnv, TeamEnv

if TYPE_CHECKING:
    import gymnasium

    from viac_bench.contracts import TaskSpec


def make_env(spec: TaskSpec, seed: int | None, goal_env: bool = False) -> gymnasium.Env:
    """Build the task's env in the standard interface (`TaskEnv`); its first `reset()` is seeded with `seed`.

    `seed=None` (a plain `gymnasium.make` of the task's Gymnasium id) leaves the first reset and the
    spaces unseeded; the builder is then given 0, so what an upstream env fixes at construction
    (Meta-World's 50 goal variations) is the same in every process. `goal_env=True` gives a
    goal-conditioned task in its Dict form (`GoalTaskEnv`) instead of the flat one the runner uses. A
    multi-agent task comes under one centralized controller (`CentralizedParallelEnv`)."""
    if goal_env and not spec.goal_conditioned:
        raise UsageError(
            f"task {spec.id} is not goal-conditioned (no {GOAL_CONDITIONED!r} tag): it has no goal_env form"
        )
    upstream = spec.upstream(seed)
    if spec.team_reward is not None:
        return TaskEnv(CentralizedParallelEnv(upstream, spec.team_reward), spec, seed)
    return (GoalTaskEnv if goal_env else TaskEnv)(upstream, spec, seed)


def make_multiagent_env(spec: TaskSpec, seed: int | None) -> MultiAgentTaskEnv:
    """Build a multi-agent task's env in the multi-agent task interface (`MultiAgentTaskEnv`); its first
    `reset()` is seeded with `seed`."""
    if spec.team_reward is None:
        raise UsageError(f"task {spec.id} is not multi-agent (it declares no team_reward)")
    return MultiAgentTaskEnv(spec.upstream(seed), spec, seed)


def make_team_env(spec: TaskSpec, seed: int | None) -> gymnasium.Env:
    """Build a multi-agent task's env as one gymnasium env for a learner of the whole team (`TeamEnv`:
    every agent's observation row and the in-play mask, every agent's action row, the team reward); its
    first `reset()` is seeded with `seed`."""
    return TeamEnv(make_multiagent_env(spec, seed), seed)
