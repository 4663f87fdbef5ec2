"""TD7 against TD3 on mujoco HalfCheetah-v5 at a short budget: learning curves, mean +- SEM over seeds.

    MUJOCO_GL=egl nice -n 10 python benchmarks/td7_learning.py run [--steps 50000] [--seeds 3]
                                                                   [--store PATH] [--workers 2]
    python benchmarks/td7_learning.py report [--store PATH]

`run` is `viac-bench run` (the real runner, into a SQLite store, resumable: run it again to finish an
interrupted campaign) on the mujoco suite's HalfCheetah with `td7` and `td3:learning_starts=25000`,
evaluated every 5000 env steps over 10 deterministic episodes (TD7's main.py protocol). td3 starts learning
at TD7's 25,000 steps, as in Fujimoto's TD3 code (start_timesteps 25e3) and so in the TD7 paper's TD3
baseline, so both have made the same number of updates at every step; every other hyperparameter is each
agent's default. `report` prints, per agent and evaluation step, the mean return +- SEM over seeds and the
mean Q-bias (TD7: of its checkpoint, `viac_bench_agents/td7.py`), and, for td7, which checkpoint each
evaluation ran (the updates it had had, of the updates made). Smoke test (proves it runs, measures nothing):
`run --steps 4000 --eval-every 2000 --eval-episodes 1 --seeds 1 --learning-starts 1000 --store /tmp/s.db`.

This is learning compute, not a timing: run it niced in the background. Timings of td7 against td3 are
`benchmarks/agent_speed.py`, on an idle machine.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

AGENTS = ("td7", "td3:learning_starts=25000")
#: The campaign's store, committed as its runs complete (a rerun on another machine then only adds the rest).
DEFAULT_STORE = Path(__file__).resolve().parent / "results" / "td7_learning.db"


def run(args: argparse.Namespace) -> int:
    exe = Path(sys.executable).with_name("viac-bench")
    cmd = [
        str(exe),
        "run",
        "--suite",
        args.suite,
        "--tasks",
        args.task,
        "--agents",
        *args.agents,
        "--seeds",
        str(args.seeds),
        "--steps",
        str(args.steps),
        "--eval-every",
        str(args.eval_every),
        "--eval-episodes",
        str(args.eval_episodes),
        "--workers",
        str(args.workers),
        "--torch-threads",
        "1",
        "--store",
        str(args.store),
        "--no-probe",
    ]
    if args.learning_starts is not None:
        cmd += ["--learning-starts", str(args.learning_starts)]
    print("$", " ".join(cmd[1:]), flush=True)
    rc = subprocess.call(cmd)
    if rc == 0:
        report(args)
    return rc


def _sem(xs: list[float]) -> float:
    if len(xs) < 2:
        return float("nan")
    m = sum(xs) / len(xs)
    return math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1) / len(xs))


def report(args: argparse.Namespace) -> int:
    from viac_bench.results.store import Store

    with Store(args.store, read_only=True) as store:  # a reader: never migrates or locks the store
        runs = {r.key: r for r in store.runs()}
        evals = store.evaluations()
    curves: dict[str, dict[int, list[dict]]] = defaultdict(lambda: defaultdict(list))
    for e in evals:
        if runs[e["run_key"]].status == "completed":
            curves[e["agent"]][e["step"]].append(e)
    if not curves:
        print(f"no completed runs in {args.store}")
        return 1
    agents = sorted(curves)
    steps = sorted({s for a in agents for s in curves[a]})
    head = [f"{a} return" for a in agents] + [f"{a} Q-bias" for a in agents]
    print("| env step | " + " | ".join(head) + " |\n" + "|---" * (1 + len(head)) + "|")
    for step in steps:
        cells, bias = [], []
        for a in agents:
            rows = curves[a].get(step, [])
            rets = [r["return_mean"] for r in rows]
            qb = [r["q_bias"] for r in rows if r["q_bias"] is not None]
            cells.append(f"{_mean(rets):.0f} ± {_sem(rets):.0f} (n={len(rets)})" if rets else "")
            bias.append(f"{_mean(qb):.1f}" if qb else "")
        print(f"| {step} | " + " | ".join(cells + bias) + " |")
    for a in agents:  # agents that evaluate a checkpoint: which one, per evaluation
        rows = [(step, r) for step in steps for r in curves[a].get(step, []) if r["policy"]]
        if not rows or rows[0][1]["policy"].get("policy") != "checkpoint":
            continue
        print(f"\n{a}: evaluated checkpoint, per step and seed: updates of the checkpoint / updates made")
        for step in steps:
            marks = [f"{r['policy']['updates']}/{r['updates']}" for s, r in rows if s == step]
            print(f"  {step}: " + "  ".join(marks))
    return 0


def _mean(xs: list[float]) -> float:
    return sum(xs) / len(xs)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name in ("run", "report"):
        p = sub.add_parser(name)
        p.add_argument("--store", type=Path, default=DEFAULT_STORE)
        if name == "run":
            p.add_argument("--suite", default="mujoco")
            p.add_argument("--task", default="HalfCheetah")
            p.add_argument("--agents", nargs="+", default=list(AGENTS))
            p.add_argument("--steps", type=int, default=50_000)
            p.add_argument("--seeds", type=int, default=3)
            p.add_argument("--eval-every", type=int, default=5_000)
            p.add_argument("--eval-episodes", type=int, default=10)
            p.add_argument("--workers", type=int, default=2)
            p.add_argument("--learning-starts", type=int, default=None, help="for a smoke test only")
    args = parser.parse_args()
    return run(args) if args.command == "run" else report(args)


if __name__ == "__main__":
    raise SystemExit(main())
