"""Env construction above the contracts: the standard task interface (`adapters`), the multi-agent task
interface (`multiagent`), the flat observation space (`spaces`), and `make_env` and its siblings, which
build a `TaskSpec`'s env in those forms (`make`)."""

from viac_bench.envs.adapters import GoalTaskEnv, TaskEnv
from viac_bench.envs.make import make_env, make_multiagent_env, make_team_env

__all__ = ["GoalTaskEnv", "TaskEnv", "make_env", "make_multiagent_env", "make_team_env"]
