"""Is SISL waterworld_v4 reproducible from its seed? The measurement that keeps it out of `multiagent`.

    python benchmarks/waterworld_seeding.py [--seeds 10] [--episodes 30]

Two measurements, each run twice in one process under the same seeded random actions (every agent's
reward averaged per step and summed over the episode):
1. one env reset with seeds 0 .. seeds-1, every reset seeded, then again with the same seeds;
2. a fresh env reset once with seed 0, then `episodes` episodes, twice.
A reproducible env gives equal returns throughout; a seeded task must (viac_bench.testing).
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np


def _episode(env: Any, rng: np.random.Generator, seed: int | None) -> float:
    env.reset(seed=seed)
    total = 0.0
    while env.agents:
        actions = {a: rng.uniform(-1, 1, env.action_space(a).shape).astype(np.float32) for a in env.agents}
        _, rewards, _, _, _ = env.step(actions)
        total += float(np.mean(list(rewards.values())))
    return total


def main() -> None:
    from pettingzoo.sisl import waterworld_v4

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--episodes", type=int, default=30)
    args = parser.parse_args()

    env = waterworld_v4.parallel_env(max_cycles=500)
    runs = [[_episode(env, np.random.default_rng(s), s) for s in range(args.seeds)] for _ in range(2)]
    equal = sum(a == b for a, b in zip(*runs, strict=True))
    print(f"1. one env, every reset seeded (seeds 0-{args.seeds - 1}) twice: {equal} of {args.seeds} equal")
    for s, (a, b) in enumerate(zip(*runs, strict=True)):
        if a != b:
            print(f"   seed {s}: {a:.2f} then {b:.2f}")

    def sequence() -> list[float]:
        fresh = waterworld_v4.parallel_env(max_cycles=500)
        rng = np.random.default_rng(0)
        return [_episode(fresh, rng, 0 if i == 0 else None) for i in range(args.episodes)]

    a, b = sequence(), sequence()
    first = next((i for i, (x, y) in enumerate(zip(a, b, strict=True)) if x != y), None)
    print(
        f"2. a fresh env, one reset with seed 0, {args.episodes} episodes, twice: mean {np.mean(a):.2f} and "
        f"{np.mean(b):.2f}; equal up to episode {first if first is not None else args.episodes}"
    )


if __name__ == "__main__":
    main()
