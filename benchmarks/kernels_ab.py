"""What each fast path of the kernels modules buys: an update with it against the same update with its eager
reference swapped in, in one process.

    python benchmarks/kernels_ab.py [--rounds 5] [--blocks 8] [--reps 20] [--only SWAP,...] [SPEC ...]

For each spec one agent is built and warmed. A round runs, in alternating blocks of `reps` updates, the agent
with every fast path (`fast`), then with one fast path replaced by its eager reference
(`viac_bench_agents.kernels` names them), and once more with nothing replaced (`null`: the machine's own
noise, the ratio two identical variants show). Blocks run in order and then in reverse, and each round visits
every spec in turn, so drifting background load hits every variant alike. A round's ratio per swap is the
median over its blocks of eager / fast (above 1: the fast path pays). Printed per spec: the median ms per
update of `fast`, and per swap the median ratio over the rounds, its min-max spread, and the decision: `pays`
when the median gain is at least 5% (`GAIN`) and the lowest round stays above the highest round of `null`,
else `noise`. A swap a spec never calls (fused_mlp outside a large best-of-n, linear_cat outside td7) is noise
too.
`--only` times the named swaps alone (and `null`), for a spec whose update is too slow to time them all.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from types import ModuleType
from typing import Any

import torch
from viac_bench_agents import kernels, td7

from viac_bench.core import agentspec
from viac_bench.run import allocator
from viac_bench.testing import random_batch

#: The least median gain (eager / fast - 1) for which a fast path is worth a private torch call.
GAIN = 0.05


def _never_fused(h: torch.Tensor) -> bool:
    """`kernels.fused_cpu_inference` declining every input: `nets.batched_mlp` takes its own layers."""
    return False


#: fast path -> (module, name, eager reference) for every place it is looked up by name; `null` swaps nothing
SWAPS: dict[str, list[tuple[ModuleType, str, Callable[..., Any]]]] = {
    "null": [],
    "fused_mlp": [(kernels, "fused_cpu_inference", _never_fused)],
    "linear_cat": [(td7, "linear_cat", kernels.linear_cat_eager)],
}


def build(spec: str, obs_dim: int = 17, act_dim: int = 6) -> tuple[Any, list[Any]]:
    """The agent of `spec`, warmed by 8 updates, and the 16 batches (256 rows) it is timed on."""
    gen = torch.Generator().manual_seed(0)
    batches = [random_batch(obs_dim, act_dim, 256, gen) for _ in range(16)]
    agent = agentspec.parse(spec).build(obs_dim, act_dim, 0, None)
    for b in batches[:8]:
        agent.update(b)
    return agent, batches


def time_round(
    agent: Any, batches: list[Any], blocks: int, reps: int, swaps: list[str]
) -> dict[str, list[float]]:
    """ms per update in each of `blocks` blocks, per variant ("fast" and each of `swaps`, keys of SWAPS)."""
    variants = ["fast", *swaps]
    times: dict[str, list[float]] = {v: [] for v in variants}
    for block in range(blocks):
        for v in variants if block % 2 == 0 else variants[::-1]:
            saved = [(m, name, getattr(m, name)) for m, name, _ in SWAPS.get(v, [])]
            try:
                for m, name, eager in SWAPS.get(v, []):
                    setattr(m, name, eager)
                t0 = time.perf_counter()
                for i in range(reps):
                    agent.update(batches[i % len(batches)])
                times[v].append((time.perf_counter() - t0) / reps * 1e3)
            finally:
                for m, name, fast in saved:
                    setattr(m, name, fast)
    return times


def decide(ratios: list[float], null: list[float]) -> str:
    """`pays` where the median gain reaches GAIN and every round clears the noise of `null`, else `noise`."""
    return "pays" if statistics.median(ratios) >= 1 + GAIN and min(ratios) > max(null) else "noise"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("specs", nargs="*", default=["td3+bon:n=64", "td7"])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--blocks", type=int, default=8)
    parser.add_argument("--reps", type=int, default=20)
    parser.add_argument(
        "--only", metavar="SWAP,...", help="time only these swaps (and null), comma-separated"
    )
    args = parser.parse_args()
    swaps = list(SWAPS) if args.only is None else ["null", *(s for s in args.only.split(",") if s != "null")]
    unknown = [s for s in swaps if s not in SWAPS]
    if unknown:
        parser.error(f"--only: {', '.join(unknown)} not a swap; valid: {', '.join(SWAPS)}")
    for name, value in (("rounds", args.rounds), ("blocks", args.blocks), ("reps", args.reps)):
        if value < 1:
            parser.error(f"--{name}={value}: must be a positive number of {name}")
    torch.set_num_threads(1)
    allocator.tune()  # as every training run does (viac_bench.run.loop)
    print(
        f"one update, batch 256, 1 thread; {args.rounds} rounds x {args.blocks} blocks x {args.reps} updates;"
        " eager / fast per swap: median over rounds [min-max]"
    )
    agents = {spec: build(spec) for spec in args.specs}
    fast_ms: dict[str, list[float]] = {spec: [] for spec in args.specs}
    ratios: dict[str, dict[str, list[float]]] = {spec: {v: [] for v in swaps} for spec in args.specs}
    for r in range(args.rounds):
        for spec in args.specs if r % 2 == 0 else args.specs[::-1]:
            times = time_round(*agents[spec], args.blocks, args.reps, swaps)
            fast_ms[spec].append(statistics.median(times["fast"]))
            for v in swaps:
                paired = (e / f for e, f in zip(times[v], times["fast"], strict=True))
                ratios[spec][v].append(statistics.median(paired))
    for spec in args.specs:
        print(f"  {spec:10s} fast {statistics.median(fast_ms[spec]):7.3f} ms", flush=True)
        for v, rs in ratios[spec].items():
            verdict = "" if v == "null" else decide(rs, ratios[spec]["null"])
            print(f"    {v:12s} x{statistics.median(rs):.3f} [{min(rs):.3f}-{max(rs):.3f}] {verdict}")


if __name__ == "__main__":
    main()
