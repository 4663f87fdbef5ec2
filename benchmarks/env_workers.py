"""Env workers: a group's envs stepped in this process against in worker processes, side by side.

    MUJOCO_GL=egl python benchmarks/env_workers.py [--steps 3000] [--learning-starts 1000] [--rounds 3]
        [--seeds 8] [--env-workers 8] [--threads T] [--spec td3:precision=bf16]
        [--tasks robotics/FetchReach-v1,metaworld/reach-v2]
    # smoke test (proves it runs, measures nothing): --steps 300 --learning-starts 200 --rounds 1 --seeds 2

RUN IT ON AN IDLE MACHINE (the load average is printed at the start and the end).

What it measures: `--seeds` seeds of `--spec` batched in one process (`viac_bench.run.loop.run_seeds`, the
loop `viac-bench run --vectorize-seeds S` runs), on each of `--tasks`, once with the envs stepped in the
process (`env_workers=0`, the default) and once per value of `--env-workers` (`viac-bench run --env-workers
N`: one worker process per env, at most N stepping at once). Rate: aggregate env steps per second, seeds x the
env steps of one seed between the TrainRecords at `--learning-starts` and `--steps` (one update per env step
after the random phase; the one evaluation falls after the window). Every timed run is a fresh process
(`throughput.in_processes`) with `--threads` torch threads (default: the cores); within a round the variants
alternate (which goes first alternates too), so drifting load hits them alike. Ratio: env workers /
in-process per round, median over rounds, per task. Records are the same either way
(tests/test_env_workers.py); only speed differs.

bf16 (`td3:precision=bf16`) runs through autocast on any CPU; it is fast only where the CPU has bf16
instructions, which the first line says (avx512_bf16 or amx_bf16 in /proc/cpuinfo).

The last line is `SUMMARY <task>_w<N>=R ...` (ratios, median over rounds).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import argparse
import statistics
from typing import Any

from throughput import _budget, _fmt, _median_ratio, _window_rate, in_processes

TASKS = ("robotics/FetchReach-v1", "metaworld/reach-v2")


def batched_rate(
    task_id: str,
    spec: str,
    seeds: int,
    steps: int,
    learning_starts: int,
    env_workers: int,
    seed: int,
    ready: Any,
) -> float:
    """Aggregate env steps/s of `seeds` seeds batched, their envs stepped with `env_workers`."""
    from viac_bench.core import registry
    from viac_bench.run import loop

    task = registry.get_task(task_id)
    budget = _budget(steps, learning_starts, seeds)
    group = [seed + i for i in range(seeds)]
    run = loop.run_seeds(task, spec, group, budget, train_every=learning_starts, env_workers=env_workers)
    ready()
    try:
        return seeds * _window_rate((rec for _, rec in run), learning_starts, steps)
    finally:
        run.close()  # closes the envs now, while their worker processes are still there to be told


def _bf16_flags() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            flags = set(f.read().split())
    except OSError:
        return "unknown (no /proc/cpuinfo)"
    found = sorted(flags & {"avx512_bf16", "amx_bf16"})
    return ", ".join(found) if found else "none (bf16 runs through autocast without native instructions)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--steps", type=int, default=3000, help="env steps per seed; timed after learning starts"
    )
    parser.add_argument("--learning-starts", type=int, default=1000)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--seeds", type=int, default=8, help="seeds batched in the one process")
    parser.add_argument(
        "--env-workers",
        default="8",
        help="comma-separated values of env_workers to set beside 0 (in-process)",
    )
    parser.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="torch threads of the run")
    parser.add_argument("--spec", default="td3:precision=bf16")
    parser.add_argument("--tasks", default=",".join(TASKS))
    args = parser.parse_args()
    workers = [int(w) for w in args.env_workers.split(",") if w]
    tasks = [t for t in args.tasks.split(",") if t]
    ls, n, s = args.learning_starts, args.steps, args.seeds
    print(
        f"env workers: {args.spec} x{s} seeds batched, env steps {ls + 1}..{n}, "
        f"torch threads {args.threads}, cpus {os.cpu_count()}; bf16 instructions: {_bf16_flags()}; "
        f"load average {os.getloadavg()[0]:.2f} (must be near 0: an idle machine)",
        flush=True,
    )
    rate: dict[tuple[str, int], list[float]] = {}
    for r in range(args.rounds):
        for task_id in tasks:
            variants = [0, *workers]
            for w in variants if r % 2 == 0 else variants[::-1]:
                job = (batched_rate, (task_id, args.spec, s, n, ls, w, 100 * r))
                (v,) = in_processes([job], args.threads)
                rate.setdefault((task_id, w), []).append(v)
                where = "in-process" if w == 0 else f"env workers {w}"
                print(f"  round {r + 1}: {task_id:24s} {where:15s} {v:8.1f} steps/s aggregate", flush=True)
    print(f"\naggregate env steps/s, median of {args.rounds} round(s); ratio = env workers / in-process")
    print(f"  {'task':24s} {'variant':15s} {'steps/s':>8s} {'ratio':>7s}  per-round ratios")
    summary: dict[str, float] = {}
    for task_id in tasks:
        base = rate[(task_id, 0)]
        print(f"  {task_id:24s} {'in-process':15s} {statistics.median(base):8.1f}")
        for w in workers:
            ours = rate[(task_id, w)]
            ratio = _median_ratio(ours, base)
            per_round = _fmt([o / b for o, b in zip(ours, base, strict=True)])
            name = f"env workers {w}"
            print(f"  {task_id:24s} {name:15s} {statistics.median(ours):8.1f} {ratio:6.2f}x  {per_round}")
            summary[f"{task_id.split('/')[-1]}_w{w}"] = ratio
    print(f"\nload average at the end: {os.getloadavg()[0]:.2f}")
    print("SUMMARY " + " ".join(f"{k}={v:.2f}" for k, v in summary.items()))


if __name__ == "__main__":
    main()
