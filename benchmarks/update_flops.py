"""Arithmetic of one gradient update per agent spec: the matmul FLOPs torch executes, forward and backward.

    python benchmarks/update_flops.py [--obs 17] [--act 6] [--batch 256] [SPEC ...]

Counts with torch.utils.flop_counter.FlopCounterMode (every matmul the update runs, 2 FLOPs per
multiply-add; element-wise ops are not counted) over two updates on random batches after one warm-up update:
the first with the actor step and the second without it (TD3's and TD7's policy delay is 2), so their mean is
the mean per update. Prints both, the mean, and the ratio of the first spec's mean to each spec's: the
steps/s ratio the arithmetic allows when both run their matmuls at the same rate and nothing else costs.
HalfCheetah's dims are the default (obs 17, act 6).
"""

from __future__ import annotations

import argparse

import torch
from torch.utils.flop_counter import FlopCounterMode

from viac_bench.core import agentspec
from viac_bench.testing import random_batch


def update_flops(spec: str, obs_dim: int, act_dim: int, batch: int) -> tuple[int, int]:
    """FLOPs of the updates with and without the actor step (the agent's second and third updates)."""
    agent = agentspec.parse(spec).build(obs_dim, act_dim, 0, None)
    gen = torch.Generator().manual_seed(0)
    agent.update(random_batch(obs_dim, act_dim, batch, gen))
    counts = []
    for _ in range(2):
        with FlopCounterMode(display=False) as counter:
            agent.update(random_batch(obs_dim, act_dim, batch, gen))
        counts.append(counter.get_total_flops())
    return counts[0], counts[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("specs", nargs="*", default=["td3", "td7"])
    parser.add_argument("--obs", type=int, default=17)
    parser.add_argument("--act", type=int, default=6)
    parser.add_argument("--batch", type=int, default=256)
    args = parser.parse_args()
    means = {}
    for spec in args.specs:
        with_actor, without = update_flops(spec, args.obs, args.act, args.batch)
        means[spec] = (without + with_actor) / 2
        ratio = means[args.specs[0]] / means[spec]
        print(
            f"{spec:20s} {without / 1e6:8.1f} MFLOP without the actor step, {with_actor / 1e6:8.1f} with it, "
            f"mean {means[spec] / 1e6:8.1f}, {args.specs[0]} / {spec}: {ratio:.3f}"
        )


if __name__ == "__main__":
    main()
