"""viac-bench: a benchmark suite for value-improved actor-critic agents.

Importing this package is cheap on purpose: no plugin, no env family and no torch is imported here.
The public ground floor for plugins (what a plugin may import, and nothing else of viac-bench) is named
once, by the `ground-floor` import contract of pyproject.toml; docs/plugins.md describes it for plugin
authors. Registries live in `viac_bench.core.registry`, agent spec strings in `viac_bench.core.agentspec`, the
standard env wrapper in `viac_bench.envs`, the single-run env loop in `viac_bench.run.loop`.
"""

__version__ = "0.1.0"
