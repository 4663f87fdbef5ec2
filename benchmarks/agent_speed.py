"""Training throughput of agents side by side: env steps per second through the product's loop, as ratios
to the first agent.

    MUJOCO_GL=egl python benchmarks/agent_speed.py [--steps 6000] [--learning-starts 1000] [--rounds 3]
        [--threads 1] [--tasks mujoco/HalfCheetah-v1,dmc/cheetah-run-v1] [--agents td3 td7 td7+expectile]
    # a team's learners against its centralized controller, three agents, parameter sharing on and off:
    MUJOCO_GL=egl python benchmarks/agent_speed.py --tasks pettingzoo/simple_spread-v1 \
        --agents td3 matd3:share=true matd3:share=false itd3
    # smoke test (proves it runs, measures nothing): --steps 2200 --rounds 1

RUN IT ON AN IDLE MACHINE (benchmarks/throughput.py says why). Each timed run is a fresh process
(`throughput.in_processes`) running `viac_bench.run.loop.run_one`, timed between its TrainRecords at steps
`--learning-starts` and `--steps` (`throughput.ours_single`); within a round the agents alternate, and the
order rotates between rounds. Every agent here makes one update per env step; a team learner steps the
task's TeamEnv, the centralized controller (a single-agent algorithm) the same task's concatenated env.
td7 trains at the ends of its episodes (policy checkpoints): on 1000-step episodes, with `--learning-starts`
and `--steps` multiples of 1000, its updates land inside the window all the same, as many as td3's. Its LAP
buffer searches a running sum over every stored row at each update, which a window of a few thousand rows
hardly sees; at a million rows it costs more (benchmarks/results/td7_learning.md). Prints each run's
steps/s, then per task the median over rounds of each agent and its ratio to the first agent (per round,
median).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import argparse
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from throughput import in_processes, ours_single  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=6000)
    parser.add_argument("--learning-starts", type=int, default=1000)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--tasks", default="mujoco/HalfCheetah-v1,dmc/cheetah-run-v1")
    parser.add_argument(
        "--agents", nargs="+", default=["td3", "td7", "td7+expectile"], help="ratios: to the first"
    )
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    tasks, agents = args.tasks.split(","), args.agents
    print(f"load average at start: {os.getloadavg()}", flush=True)
    rate: dict[tuple[str, str], list[float]] = {}
    for r in range(args.rounds):
        order = agents[r % len(agents) :] + agents[: r % len(agents)]
        for task in tasks:
            for spec in order:
                job = (ours_single, (task, spec, args.steps, args.learning_starts, r, args.device))
                (v,) = in_processes([job], args.threads)
                rate.setdefault((task, spec), []).append(v)
                print(f"  round {r + 1}: {spec:16s} {task}: {v:7.1f} steps/s", flush=True)
    print(
        f"\nenv steps/s over steps {args.learning_starts + 1}..{args.steps}, one update per env step, torch "
        f"threads {args.threads}, median of {args.rounds} round(s); ratio = agent / {agents[0]} per round, "
        "median"
    )
    for task in tasks:
        base = rate[(task, agents[0])]
        for spec in agents:
            mine = rate[(task, spec)]
            ratio = statistics.median(m / b for m, b in zip(mine, base, strict=True))
            print(f"  {task:24s} {spec:16s} {statistics.median(mine):8.1f} steps/s  {ratio:5.2f}x")
    print(f"load average at end: {os.getloadavg()}")


if __name__ == "__main__":
    main()
