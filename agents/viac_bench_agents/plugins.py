"""The built-in algorithms and operators as the registry sees them: each entry point of this package names
one of these declarations. A declaration holds the config (`viac_bench_agents.config`, free of torch), a
`Deferred` builder and the algorithm's capabilities, so loading a plugin imports no learning code: the
driver lists, parses, checks and plans agents without torch, and only the worker that builds one imports it.
"""

from __future__ import annotations

from viac_bench.contracts import AgentPlugin, Deferred, OperatorPlugin
from viac_bench_agents import config

TD3 = AgentPlugin(
    "td3",
    config.TD3Config,
    Deferred("viac_bench_agents.td3:TD3", supports_seed_axis=True, supports_device=True),
    "TD3 (Fujimoto et al. 2018): twin critics, delayed deterministic actor",
)
SAC = AgentPlugin(
    "sac",
    config.SACConfig,
    Deferred("viac_bench_agents.sac:SAC", supports_seed_axis=True, supports_device=True),
    "SAC (Haarnoja et al. 2018): twin soft critics, learned temperature",
)
TD7 = AgentPlugin(
    "td7",
    config.TD7Config,
    Deferred("viac_bench_agents.td7:TD7", seed_axis_note=config.TD7_SEED_AXIS_NOTE, supports_device=True),
    "TD7 (Fujimoto et al. 2023): TD3 on SALE embeddings, LAP replay, value clipping, policy checkpoints",
)
MATD3 = AgentPlugin(
    "matd3",
    config.MATD3Config,
    Deferred(
        "viac_bench_agents.matd3:MATD3", supports_seed_axis=True, supports_device=True, learns_team=True
    ),
    "MATD3: decentralized TD3 actors, centralized twin critics on the team reward (multi-agent tasks)",
)
MASAC = AgentPlugin(
    "masac",
    config.MASACConfig,
    Deferred(
        "viac_bench_agents.masac:MASAC", supports_seed_axis=True, supports_device=True, learns_team=True
    ),
    "MASAC: decentralized SAC actors, centralized twin soft critics on the team reward (multi-agent tasks)",
)
ITD3 = AgentPlugin(
    "itd3",
    config.ITD3Config,
    Deferred("viac_bench_agents.itd3:ITD3", supports_seed_axis=True, supports_device=True, learns_team=True),
    "ITD3: independent TD3 learners, each agent's twin critics on its own observation and action",
)
ISAC = AgentPlugin(
    "isac",
    config.ISACConfig,
    Deferred("viac_bench_agents.isac:ISAC", supports_seed_axis=True, supports_device=True, learns_team=True),
    "ISAC: independent SAC learners, each agent's twin soft critics on its own observation and action",
)

NONE = OperatorPlugin(
    "none",
    config.NoneConfig,
    Deferred("viac_bench_agents.operators:NoOperator"),
    "the algorithm's own target and MSE critic loss",
)
EXPECTILE = OperatorPlugin(
    "expectile",
    config.ExpectileConfig,
    Deferred("viac_bench_agents.operators:Expectile"),
    "expectile critic loss (tau=0.75): VI-TD3 / VI-SAC",
)
BON = OperatorPlugin(
    "bon",
    config.BonConfig,
    Deferred("viac_bench_agents.operators:BestOfN"),
    "bootstrap from the best of n target-policy actions (n=64)",
)
PG = OperatorPlugin(
    "pg",
    config.PgConfig,
    Deferred("viac_bench_agents.operators:PolicyGradient"),
    "k Adam steps of policy improvement on a copy in the target",
)
