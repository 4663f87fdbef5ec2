import os

os.environ.setdefault("MUJOCO_GL", "egl")

import torch  # noqa: E402

# Two cores: one intra-op thread per test process keeps small-tensor tests fast and timings stable.
torch.set_num_threads(1)
