"""Replay sampling speed: viac_bench.learning.buffer.ReplayBuffer against a numpy six-array buffer (SB3's
layout), and
the prioritized buffer's round trip (viac_bench.learning.prioritized: td7's LAP).

    python benchmarks/buffer_sampling.py [--size 1000000] [--obs 17] [--act 6] [--batch 256] [--reps 2000]

Fills both buffers with `size` random transitions, then times `sample(batch)` (indices drawn, rows gathered,
float32 torch tensors out) in alternating rounds so background load hits both alike. Prints the median
microseconds per call of each and their ratio; one torch thread. Then, in the same rounds, a
`PrioritizedReplayBuffer` of `size` rows at random priorities: `sample(batch)` (a float64 running sum over
every row, then a search) followed by `update_priority` of the batch's rows, what each td7 update costs
its buffer.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from viac_bench.learning.buffer import ReplayBuffer
from viac_bench.learning.prioritized import PrioritizedReplayBuffer


class NumpyBuffer:
    """Six preallocated numpy arrays, gathered one by one, then torch (the layout of SB3's ReplayBuffer)."""

    def __init__(self, obs: int, act: int, capacity: int) -> None:
        self.obs = np.zeros((capacity, obs), np.float32)
        self.next_obs = np.zeros((capacity, obs), np.float32)
        self.action = np.zeros((capacity, act), np.float32)
        self.reward = np.zeros(capacity, np.float32)
        self.terminated = np.zeros(capacity, np.float32)
        self.truncated = np.zeros(capacity, np.float32)
        self.size = capacity
        self.rng = np.random.default_rng(0)

    def sample(self, n: int) -> tuple[torch.Tensor, ...]:
        idx = self.rng.integers(0, self.size, n)
        arrays = (self.obs, self.action, self.reward, self.next_obs, self.terminated, self.truncated)
        return tuple(torch.from_numpy(a[idx]) for a in arrays)


def _time(fn, reps: int) -> float:
    t0 = time.perf_counter()
    for _ in range(reps):
        fn()
    return (time.perf_counter() - t0) / reps * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=1_000_000)
    parser.add_argument("--obs", type=int, default=17)
    parser.add_argument("--act", type=int, default=6)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--reps", type=int, default=2000)
    parser.add_argument("--rounds", type=int, default=7)
    args = parser.parse_args()
    torch.set_num_threads(1)

    ours = ReplayBuffer(args.obs, args.act, args.size)
    ours._data.copy_(torch.randn(args.size, ours.width))  # filled, as after `size` adds
    ours.size = args.size
    theirs = NumpyBuffer(args.obs, args.act, args.size)
    rng = np.random.default_rng(0)
    theirs.obs[:] = rng.standard_normal(theirs.obs.shape)
    theirs.next_obs[:] = rng.standard_normal(theirs.next_obs.shape)

    t_add = time.perf_counter()
    small = ReplayBuffer(args.obs, args.act, 10_000)
    o, a = np.zeros(args.obs, np.float32), np.zeros(args.act, np.float32)
    for _ in range(10_000):
        small.add(o, a, 0.0, o, False, False)
    add_us = (time.perf_counter() - t_add) / 10_000 * 1e6

    lap = PrioritizedReplayBuffer(args.obs, args.act, args.size)
    lap._data.copy_(ours._data)
    lap.size = args.size
    lap.priority.copy_(torch.rand(args.size) + 1.0)
    new_priority = torch.rand(args.batch) + 1.0

    def lap_round_trip() -> None:
        lap.update_priority(lap.sample(args.batch).index, new_priority)

    a_times, b_times, c_times = [], [], []
    for _ in range(args.rounds):
        a_times.append(_time(lambda: ours.sample(args.batch), args.reps))
        b_times.append(_time(lambda: theirs.sample(args.batch), args.reps))
        c_times.append(_time(lap_round_trip, max(1, args.reps // 10)))
    a, b, c = statistics.median(a_times), statistics.median(b_times), statistics.median(c_times)
    shape = f"buffer {args.size} x (obs {args.obs}, act {args.act}), batch {args.batch}"
    print(f"{shape}, {args.rounds} rounds of {args.reps}")
    print(f"  viac_bench ReplayBuffer.sample (packed index_select): {a:8.1f} us  (median)")
    print(f"  numpy six-array gather + torch.from_numpy:              {b:8.1f} us  (median)")
    print(f"  ratio numpy / ours: {b / a:.2f}x;  ReplayBuffer.add: {add_us:.1f} us per transition")
    print(f"  PrioritizedReplayBuffer.sample + update_priority:      {c:8.1f} us  (median)")


if __name__ == "__main__":
    main()
