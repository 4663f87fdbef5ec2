"""Mean return of the uniform random policy, the `low` of the normalizers whose source names this script.

    python benchmarks/random_scores.py [--episodes 100] [--tasks classic/Pendulum-v1 ...]

Prints one line per task (mean +- SEM over episodes) and the value written into the suite module.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from viac_bench.core import registry
from viac_bench.envs import make_env


def random_return(task_id: str, episodes: int, seed: int = 0) -> tuple[float, float]:
    spec = registry.get_task(task_id)
    env = make_env(spec, seed)
    rng = np.random.default_rng(seed)
    returns = []
    for _ in range(episodes):
        env.reset()
        total, done = 0.0, False
        while not done:
            _, r, terminated, truncated, _ = env.step(rng.uniform(-1, 1, env.action_space.shape))
            total += r
            done = terminated or truncated
        returns.append(total)
    arr = np.asarray(returns)
    return float(arr.mean()), float(arr.std(ddof=1) / math.sqrt(len(arr)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--tasks", nargs="*")
    args = parser.parse_args()
    specs, _ = registry.task_index()
    ids = args.tasks or [t for t, s in specs.items() if "random_scores.py" in s.normalizer.source]
    for tid in ids:
        mean, sem = random_return(tid, args.episodes)
        print(
            f"{tid:40s} random return {mean:10.3f} +- {sem:.3f}"
            f"  (normalizer low now {specs[tid].normalizer.low})"
        )


if __name__ == "__main__":
    main()
