"""A uniform replay buffer over preallocated torch storage, and the `Batch` every agent's update takes.

All fields of a transition live in one packed float32 tensor [capacity, width] (obs | action | reward |
next_obs | terminated | truncated | optional achieved/desired goals), so sampling a batch is one
`index_select` and a few views, not six gathers (benchmarks/buffer_sampling.py compares the two). `terminated`
and `truncated` are stored apart: only `terminated` stops bootstrapping. Each row also records its episode
index and step within the episode, which is what hindsight relabeling (`viac_bench.learning.her`) needs to
find future
states of the same episode; the goals are stored only when the buffer is made with `goal_dim > 0`
(`achieved_goal`: the goal achieved by `next_obs`).

`state_dict()` / `load_state_dict()` restore the contents, the write position and the sampling RNG exactly,
so a resumed run draws the same batches as one that never stopped.
"""

from __future__ import annotations

import dataclasses
from typing import Any, SupportsFloat

import numpy as np
import torch

from viac_bench.contracts import Batch


def stack_batches(batches: list[Batch]) -> Batch:
    """S batches [B, ...] -> one batch [S, B, ...], field by field: what an agent holding S seeds on a
    leading axis updates on (`viac_bench.run.loop.run_seeds`)."""
    fields = dataclasses.fields(batches[0])
    return type(batches[0])(**{f.name: torch.stack([getattr(b, f.name) for b in batches]) for f in fields})


class ReplayBuffer:
    """A FIFO ring of `capacity` transitions with uniform sampling (with replacement)."""

    def __init__(self, obs_dim: int, act_dim: int, capacity: int, seed: int = 0, goal_dim: int = 0) -> None:
        if capacity < 1:
            raise ValueError(f"replay capacity must be >= 1, got {capacity}")
        self.obs_dim, self.act_dim, self.goal_dim, self.capacity = obs_dim, act_dim, goal_dim, capacity
        o, a, g = obs_dim, act_dim, goal_dim
        # column layout of the packed rows
        self._obs = slice(0, o)
        self._act = slice(o, o + a)
        self._rew = o + a
        self._next = slice(o + a + 1, 2 * o + a + 1)
        self._term = 2 * o + a + 1
        self._trunc = 2 * o + a + 2
        self._achieved = slice(2 * o + a + 3, 2 * o + a + 3 + g)
        self._desired = slice(2 * o + a + 3 + g, 2 * o + a + 3 + 2 * g)
        self.width = 2 * o + a + 3 + 2 * g
        # torch.empty: pages are touched only when written, so a 1e6 buffer costs what it holds.
        self._data = torch.empty((capacity, self.width), dtype=torch.float32)
        self._np = self._data.numpy()  # shares memory: one row is written from numpy without torch dispatch
        self._episode = np.zeros(capacity, dtype=np.int64)
        self._episode_step = np.zeros(capacity, dtype=np.int64)
        self._row = np.empty(self.width, dtype=np.float32)
        self.ptr = 0
        self.size = 0
        self.episode = 0
        self.episode_step = 0
        self._gen = torch.Generator().manual_seed(int(seed))

    def __len__(self) -> int:
        return self.size

    def add(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: SupportsFloat,
        next_obs: np.ndarray,
        terminated: bool,
        truncated: bool,
        achieved_goal: np.ndarray | None = None,
        desired_goal: np.ndarray | None = None,
    ) -> None:
        """Store one transition; the episode counter advances after a terminated or truncated one."""
        row = self._row
        row[self._obs] = obs
        row[self._act] = action
        row[self._rew] = reward
        row[self._next] = next_obs
        row[self._term] = float(terminated)
        row[self._trunc] = float(truncated)
        if self.goal_dim:
            if achieved_goal is None or desired_goal is None:
                raise ValueError("this buffer stores goals: pass achieved_goal and desired_goal")
            row[self._achieved] = achieved_goal
            row[self._desired] = desired_goal
        self._np[self.ptr] = row
        self._episode[self.ptr] = self.episode
        self._episode_step[self.ptr] = self.episode_step
        self.ptr = (self.ptr + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)
        self.episode_step += 1
        if terminated or truncated:
            self.episode += 1
            self.episode_step = 0

    def end_episode(self) -> None:
        """Close the episode being written without a terminal flag (a resumed run restarts its env): the next
        row starts a new episode, so hindsight relabeling never joins two env episodes."""
        if self.episode_step:
            self.episode += 1
            self.episode_step = 0

    def sample_indices(self, batch_size: int) -> torch.Tensor:
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        return torch.randint(0, self.size, (batch_size,), generator=self._gen)

    def sample(self, batch_size: int) -> Batch:
        """`batch_size` transitions drawn uniformly with replacement."""
        return self.batch(self.sample_indices(batch_size))

    def batch(self, idx: torch.Tensor) -> Batch:
        """The transitions at rows `idx` (for relabeling schemes that choose their own rows)."""
        rows = self._data.index_select(0, idx)
        return Batch(
            obs=rows[:, self._obs],
            action=rows[:, self._act],
            reward=rows[:, self._rew],
            next_obs=rows[:, self._next],
            terminated=rows[:, self._term],
            truncated=rows[:, self._trunc],
        )

    def goals(self, idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Achieved and desired goals at rows `idx` (buffers made with goal_dim > 0)."""
        if not self.goal_dim:
            raise ValueError("this buffer stores no goals (goal_dim=0)")
        rows = self._data.index_select(0, idx)
        return rows[:, self._achieved], rows[:, self._desired]

    def episode_index(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Episode number and step within the episode of rows `idx` (for HER's future-state sampling)."""
        return self._episode[idx], self._episode_step[idx]

    def bookkeeping(self) -> tuple[np.ndarray, np.ndarray]:
        """The episode number and step within the episode of every row [capacity] (read-only views; rows at
        or past `size` of a buffer not yet full are meaningless)."""
        episode, step = self._episode.view(), self._episode_step.view()
        episode.flags.writeable = step.flags.writeable = False
        return episode, step

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly: filled rows, positions, counters, the sampling RNG."""
        n = self.size
        return {
            "shape": [self.obs_dim, self.act_dim, self.goal_dim, self.capacity],
            "data": self._data[:n].clone(),
            "episode_of_row": torch.from_numpy(self._episode[:n].copy()),
            "episode_step_of_row": torch.from_numpy(self._episode_step[:n].copy()),
            "ptr": self.ptr,
            "size": self.size,
            "episode": self.episode,
            "episode_step": self.episode_step,
            "rng": self._gen.get_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        shape = [self.obs_dim, self.act_dim, self.goal_dim, self.capacity]
        if list(state["shape"]) != shape:
            raise ValueError(
                f"buffer state has shape {state['shape']} (obs, act, goal, capacity); this is {shape}"
            )
        n = int(state["size"])
        self._data[:n] = state["data"]
        self._episode[:n] = state["episode_of_row"].numpy()
        self._episode_step[:n] = state["episode_step_of_row"].numpy()
        self.ptr, self.size = int(state["ptr"]), n
        self.episode, self.episode_step = int(state["episode"]), int(state["episode_step"])
        self._gen.set_state(state["rng"])
