"""viac-bench's agents: TD3 and SAC with the value-improvement operators (filled by the agents issue).

They register through the `viac_bench.agents` and `viac_bench.operators` entry-point groups declared in
this distribution's pyproject.toml, the same path a third party uses.
"""

__version__ = "0.1.0"
