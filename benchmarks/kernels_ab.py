"""What each fast path of the kernels modules buys: an update with it against the same update with its eager
reference swapped in, in one process.

    python benchmarks/kernels_ab.py [--blocks 16] [--reps 40] [SPEC ...]

For each spec one agent is built and warmed; then, in alternating blocks of `reps` updates, the agent runs
with every fast path (`fast`) and with one fast path replaced by its eager reference
(`viac_bench.learning.kernels`
and `viac_bench_agents.kernels` name them). Blocks run in order and then in reverse, so drifting background
load hits every variant alike. Prints the median ms per update of `fast` and, per fast path, the median of
the paired ratios eager / fast (above 1: the fast path pays). A swap a spec never calls (copy_ outside pg)
shows the noise of the machine.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from types import ModuleType
from typing import Any

import torch
from viac_bench_agents import kernels, sac, td3, td7

from viac_bench.core import agentspec
from viac_bench.learning import kernels as framework_kernels
from viac_bench.run import allocator
from viac_bench.testing import random_batch

#: fast path -> (module, name, eager reference) for every place it is looked up by name
SWAPS: dict[str, list[tuple[ModuleType, str, Callable[..., Any]]]] = {
    "adam_step": [(m, "adam_step", kernels.adam_step_eager) for m in (td3, sac, td7, kernels)],
    "clear_grads": [(m, "clear_grads", kernels.clear_grads_eager) for m in (td3, sac, td7, kernels)],
    "parameters": [(kernels, "parameters", kernels.parameters_eager)],
    "lerp_": [(framework_kernels, "lerp_", framework_kernels.lerp_eager)],
    "copy_": [(kernels, "copy_", kernels.copy_eager)],
}


def time_swaps(
    spec: str, blocks: int, reps: int, obs_dim: int = 17, act_dim: int = 6
) -> dict[str, list[float]]:
    """ms per update of `spec` in each block, per variant ("fast" and each key of SWAPS)."""
    gen = torch.Generator().manual_seed(0)
    batches = [random_batch(obs_dim, act_dim, 256, gen) for _ in range(16)]
    agent = agentspec.parse(spec).build(obs_dim, act_dim, 0, None)
    for b in batches[:8]:
        agent.update(b)
    variants = ["fast", *SWAPS]
    times: dict[str, list[float]] = {v: [] for v in variants}
    for block in range(blocks):
        for v in variants if block % 2 == 0 else variants[::-1]:
            saved = [(m, name, getattr(m, name)) for m, name, _ in SWAPS.get(v, [])]
            try:
                for m, name, eager in SWAPS.get(v, []):
                    setattr(m, name, eager)
                t0 = time.perf_counter()
                for i in range(reps):
                    agent.update(batches[i % 16])
                times[v].append((time.perf_counter() - t0) / reps * 1e3)
            finally:
                for m, name, fast in saved:
                    setattr(m, name, fast)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("specs", nargs="*", default=["td3", "sac", "td3+pg"])
    parser.add_argument("--blocks", type=int, default=16)
    parser.add_argument("--reps", type=int, default=40)
    args = parser.parse_args()
    torch.set_num_threads(1)
    allocator.tune()  # as every training run does (viac_bench.run.loop)
    print(f"one update, batch 256, 1 thread; {args.blocks} blocks x {args.reps}; eager / fast per swap")
    for spec in args.specs:
        times = time_swaps(spec, args.blocks, args.reps)
        fast = times["fast"]
        ratios = {v: statistics.median(e / f for e, f in zip(times[v], fast, strict=True)) for v in SWAPS}
        cells = "  ".join(f"{v} x{r:.3f}" for v, r in ratios.items())
        print(f"  {spec:10s} fast {statistics.median(fast):7.3f} ms  {cells}", flush=True)


if __name__ == "__main__":
    main()
