"""viac-bench's agents: TD3, SAC and TD7 with the value-improvement operators none, expectile, bon and pg.

Registered through the `viac_bench.agents` (td3, sac, td7) and `viac_bench.operators` (none, expectile, bon,
pg) entry-point groups of this distribution's pyproject.toml, the same path a third party uses; every
operator works with every algorithm. Modules: `td3`, `sac`, `td7` (one agent each, read top to bottom),
`operators`, `nets` (batched ensemble MLPs and the twin critics), `seeds` (the seed axis), `training`
(precision, Adam, checkpoints), `kernels` (every fast path, each beside its eager reference), `config` (the
hyperparameters TD3 and SAC share). Only the framework's ground floor is imported (pyproject.toml's
`ground-floor` import contract).
"""

__version__ = "0.1.0"
