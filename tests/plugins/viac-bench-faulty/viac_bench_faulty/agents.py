"""Agents that misbehave on purpose: TD3 whose actions are NaN, TD3 whose update raises, and a `td3` that
claims the built-in's name. Declarations only: torch is imported by the worker that builds one."""

from viac_bench_agents.config import TD3Config

from viac_bench.contracts import AgentPlugin, Deferred

NAN_ACTIONS = AgentPlugin(
    "nan-actions",
    TD3Config,
    Deferred("viac_bench_faulty.learners:NanActions", supports_seed_axis=True),
    "TD3 whose every action is NaN",
)
RAISING_UPDATE = AgentPlugin(
    "raising-update",
    TD3Config,
    Deferred("viac_bench_faulty.learners:RaisingUpdate", supports_seed_axis=True),
    "TD3 whose update raises",
)
CLASHING_TD3 = AgentPlugin(
    "td3",
    TD3Config,
    Deferred("viac_bench_faulty.learners:NanActions", supports_seed_axis=True),
    "a td3 of another package: refused beside the built-in's",
)
