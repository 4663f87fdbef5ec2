"""The learning curve of fidelity's TD3 Pendulum seed 0, evaluated every 2500 steps (the log beside it).

It explains that seed's outlier final return: a deterministic, temporary dip at step 15000.
"""

import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import torch  # noqa: E402

from viac_bench.contracts import Budget  # noqa: E402
from viac_bench.core import registry  # noqa: E402
from viac_bench.run.events import EvalRecord  # noqa: E402
from viac_bench.run.loop import run_one  # noqa: E402

torch.set_num_threads(1)
task = registry.get_task("classic/Pendulum-v1")
t = time.time()
for r in run_one(task, "td3", 0, Budget(20_000, 2_500, 10, 1, learning_starts=1_000)):
    if isinstance(r, EvalRecord):
        print(
            f"step {r.step:6d} updates {r.updates:6d} return {r.mean_return:8.1f} q_bias {r.q_bias:7.1f} "
            f"episodes {[round(x) for x in r.returns]} ({time.time() - t:.0f} s)",
            flush=True,
        )
