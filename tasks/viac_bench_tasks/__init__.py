"""viac-bench's built-in task suites, registered through the `viac_bench.tasks` entry-point group.

Each suite is its own module and imports only `viac_bench.contracts` and `_builders`; the env families
(dm_control, gymnasium_robotics, metaworld) are imported inside the builders, when an env is made.
"""

__version__ = "0.1.0"
