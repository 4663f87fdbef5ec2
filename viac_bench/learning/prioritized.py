"""A prioritized replay buffer (proportional sampling, no importance weights), for any algorithm or plugin.

Row i is drawn with probability p_i / sum_j p_j. The learner sets the priorities of the rows it trained on
(`update_priority`) and a newly stored row starts at `max_priority`, the largest priority written so far,
which the learner may reset to the largest one stored (`reset_max_priority`). This is the buffer of
loss-adjusted prioritized replay (LAP, Fujimoto, Meger and Precup 2020, arXiv 2007.06049) as TD7 uses it
(sfujim/TD7, buffer.py): priorities max(|delta|, 1)^0.4 with a Huber loss in place of importance weights
(LAP's result: that pair has the expected gradient of the mean squared error under uniform sampling), and
`reset_max_priority` at every target-network update. The priority formula and the loss are the learner's
(viac_bench_agents/td7.py); this module only stores, samples and updates.

An agent that wants it builds it in its optional `make_replay_buffer` (viac_bench.contracts.Agent): the env
loop
then stores transitions in it, samples every batch from it (through hindsight relabeling too: the
`HindsightSampler` draws rows with `sample_indices`, prioritized here, and reads them with `batch`) and
checkpoints it with the run. Its batches are `IndexedBatch`es that carry the rows they came from, so the
agent writes priorities back with `update_priority(batch.index, p)`.

Numbers. Priorities are float32 (as TD7's); the running sum that sampling searches is float64: in float32,
a running sum past a million resolves steps of 0.0625 (past two million, 0.125), so a row's share would be
its priority rounded to that step (a priority of 1.1 drawn as 1.125), while in float64 every share is exact
to about 1e-16 of the total. The
draw is one float64 uniform per row of the batch from the buffer's own generator, so `state_dict()` /
`load_state_dict()` (contents, priorities, `max_priority`, positions, RNG) resume sampling exactly.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import torch

from viac_bench.contracts import Batch
from viac_bench.learning.buffer import ReplayBuffer


@dataclass(frozen=True)
class IndexedBatch(Batch):
    """A `Batch` that knows the buffer rows it was read from (for writing priorities back)."""

    index: torch.Tensor
    """[B] int64: row of each transition in its buffer"""


class PrioritizedReplayBuffer(ReplayBuffer):
    """A FIFO ring of `capacity` transitions, sampled in proportion to per-row priorities with replacement."""

    def __init__(self, obs_dim: int, act_dim: int, capacity: int, seed: int = 0, goal_dim: int = 0) -> None:
        super().__init__(obs_dim, act_dim, capacity, seed=seed, goal_dim=goal_dim)
        self.priority = torch.zeros(capacity, dtype=torch.float32)
        self.max_priority = 1.0
        """What a newly stored row gets (TD7's initial 1)."""

    def add(self, *args: Any, **kwargs: Any) -> None:
        """`ReplayBuffer.add`; the new row starts at `max_priority` (drawn soon, then re-prioritized)."""
        row = self.ptr
        super().add(*args, **kwargs)
        self.priority[row] = self.max_priority

    def probabilities(self) -> torch.Tensor:
        """Each stored row's probability of being drawn, p_i / sum_j p_j [size] (float64)."""
        p = self.priority[: self.size].double()
        return p / p.sum()

    def sample_indices(self, batch_size: int) -> torch.Tensor:
        """Rows drawn with probability p_i / sum_j p_j: u uniform in [0, total), then the row where the
        cumulative sum first exceeds u (rows with priority 0 are never drawn)."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        csum = torch.cumsum(self.priority[: self.size], 0, dtype=torch.float64)
        total = float(csum[-1])
        if not total > 0.0:
            raise ValueError("every stored priority is 0: nothing can be drawn")
        u = torch.rand(batch_size, generator=self._gen, dtype=torch.float64) * total
        # right=True: row i owns [csum[i-1], csum[i]); the clamp covers u rounding up to the total
        return torch.searchsorted(csum, u, right=True).clamp_(max=self.size - 1)

    def batch(self, idx: torch.Tensor) -> IndexedBatch:
        """The transitions at rows `idx`, carrying `idx`."""
        plain = super().batch(idx)
        return IndexedBatch(**{f.name: getattr(plain, f.name) for f in dataclasses.fields(Batch)}, index=idx)

    def update_priority(self, index: torch.Tensor, priority: torch.Tensor) -> None:
        """Set the priorities of rows `index` [B] to `priority` [B] (any device) and raise `max_priority` to
        their largest. A row drawn twice in one batch keeps one of its values (its copies' TD errors differ
        only by the target's own noise, or by the goals hindsight relabeling gave them)."""
        p = priority.detach().reshape(-1).to("cpu", torch.float32)
        if p.numel() != index.numel():
            raise ValueError(f"{p.numel()} priorities for {index.numel()} rows")
        if not bool(torch.isfinite(p).all()) or bool((p < 0).any()):
            raise ValueError("priorities must be finite and >= 0")
        self.priority[index.to("cpu")] = p
        self.max_priority = max(self.max_priority, float(p.max()))

    def reset_max_priority(self) -> None:
        """`max_priority` <- the largest stored priority (TD7 does this at every target-network update)."""
        if self.size:
            self.max_priority = float(self.priority[: self.size].max())

    def state_dict(self) -> dict[str, Any]:
        out = super().state_dict()
        out["priority"] = self.priority[: self.size].clone()
        out["max_priority"] = self.max_priority
        return out

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if "priority" not in state:
            raise ValueError("buffer state has no priorities: it was saved by a uniform ReplayBuffer")
        super().load_state_dict(state)
        self.priority.zero_()
        self.priority[: self.size] = state["priority"]
        self.max_priority = float(state["max_priority"])
