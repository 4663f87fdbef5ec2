"""Time of one gradient update per agent spec (batch 256, 256-256 nets by default), one torch thread.

    python benchmarks/update_speed.py [--obs 17] [--act 6] [--reps 200] [SPEC ...]

Specs are timed in alternating rounds (so background load hits all alike); prints the median milliseconds
per update of each and its ratio to the first spec.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from viac_bench import agentspec
from viac_bench.testing import random_batch

DEFAULT = [
    "td3",
    "td3+expectile",
    "td3+bon:n=16",
    "td3+bon",
    "td3+pg",
    "td3+pg:k=4",
    "sac",
    "sac+expectile",
    "sac+bon:n=16",
    "sac+pg",
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("specs", nargs="*", default=DEFAULT)
    parser.add_argument("--obs", type=int, default=17)
    parser.add_argument("--act", type=int, default=6)
    parser.add_argument("--reps", type=int, default=100)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    gen = torch.Generator().manual_seed(0)
    batches = [random_batch(args.obs, args.act, 256, gen) for _ in range(16)]
    agents = {s: agentspec.parse(s).build(args.obs, args.act, 0) for s in args.specs}
    for a in agents.values():
        for b in batches[:4]:
            a.update(b)
    times: dict[str, list[float]] = {s: [] for s in agents}
    for _ in range(args.rounds):
        for s, a in agents.items():
            t0 = time.perf_counter()
            for i in range(args.reps):
                a.update(batches[i % 16])
            times[s].append((time.perf_counter() - t0) / args.reps * 1e3)
    base = statistics.median(times[args.specs[0]])
    head = f"one update, batch 256, obs {args.obs}, act {args.act}, 1 thread"
    print(f"{head}; median of {args.rounds} x {args.reps}")
    for s in agents:
        m = statistics.median(times[s])
        print(f"  {s:24s} {m:7.2f} ms   x{m / base:.2f}")


if __name__ == "__main__":
    main()
