"""viac-bench's agents: TD3 and SAC with the value-improvement operators none, expectile, bon and pg.

Registered through the `viac_bench.agents` (td3, sac) and `viac_bench.operators` (none, expectile, bon, pg)
entry-point groups of this distribution's pyproject.toml, the same path a third party uses; every operator
works with both algorithms. Modules: `td3`, `sac` (one agent each, read top to bottom), `operators`,
`nets` (batched ensemble MLPs and shared helpers), `config` (the hyperparameters both share). Only the
framework's ground floor is imported: viac_bench.api, viac_bench.targets, viac_bench.buffer.
"""

__version__ = "0.1.0"
