"""An example third-party plugin for viac-bench (see docs/plugins.md of viac-bench).

It registers, through entry points only (this distribution's pyproject.toml):

- the algorithm `ddpg` (group `viac_bench.agents`, module `ddpg`): DDPG as re-implemented in the TD3 paper;
- the operator `softmax` (group `viac_bench.operators`, module `softmax`): a softmax-weighted bootstrap over
  n sampled target-policy actions, between the plain target (beta=0 averages) and best-of-n (beta=inf);
- the suite `delayed` (group `viac_bench.tasks`, module `delayed`): Pendulum and InvertedPendulum with
  rewards withheld and paid every D=10 steps and at the episode's end.

Nothing is imported here: the registries import a module only when one of its names is looked up.
"""

__version__ = "0.1.0"
