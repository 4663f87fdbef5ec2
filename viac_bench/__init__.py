"""viac-bench: a benchmark suite for value-improved actor-critic agents.

Importing this package is cheap on purpose: no plugin, no env family and no torch is imported here.
The public ground floor for plugins is `viac_bench.api` (contracts), `viac_bench.envs` (the standard env
wrapper), `viac_bench.targets` (td_target, Polyak, expectile loss), `viac_bench.buffer` (replay) and
`viac_bench.testing` (conformance checks); registries live in `viac_bench.registry`, agent spec strings in
`viac_bench.agentspec`, the single-run env loop in `viac_bench.loop`.
"""

__version__ = "0.1.0"
