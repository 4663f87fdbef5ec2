"""TD3 with hindsight relabeling on the sparse suite's FetchReach: does it reach 90% success in 10k env steps?

    MUJOCO_GL=egl python benchmarks/her_fetchreach.py [--seeds 0] [--steps 10000] [--her future:k=4]
                                                      [--agent td3] [--learning-starts 1000]

The acceptance check of hindsight relabeling: TD3 with HER (`future`, k=4) reaches >= 90% evaluation
success on FetchReach within 10k env steps, for every seed run. It is a learning check, minutes of
training, so the test suite does not run it (tests/test_her.py only checks that this script's arguments
reach the run and that its verdict is its exit status): run it after a change to HER, the replay buffer,
TD3 or the env loop.

One run per seed through the real env loop (`viac_bench.run.loop.run_one`), evaluated every 1000 env
steps over 10 deterministic episodes. Prints the success rate of every evaluation and, per seed, the
first step with >= 90% success (or that it was not reached). Exit status 0 iff every seed reached 90%
within the budget.

Why these settings: FetchReach's episodes are 50 steps, so 1000 random steps (20 episodes) fill the buffer
with varied goals before learning starts; the agent's other hyperparameters are the paper's TD3 defaults.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import torch  # noqa: E402

from viac_bench.contracts import Budget  # noqa: E402
from viac_bench.core import registry  # noqa: E402
from viac_bench.results import stats
from viac_bench.run.events import EvalRecord  # noqa: E402
from viac_bench.run.loop import run_one  # noqa: E402

TARGET = 0.9


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0", help="comma-separated seeds (default 0)")
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--her", default="future:k=4", help="HER spec, or none")
    parser.add_argument("--agent", default="td3")
    parser.add_argument("--learning-starts", type=int, default=1_000)
    parser.add_argument("--eval-every", type=int, default=1_000)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    task = registry.get_suite("sparse").task("FetchReach")
    budget = Budget(args.steps, args.eval_every, args.eval_episodes, 1, learning_starts=args.learning_starts)
    her = None if args.her == "none" else args.her
    print(f"task {task.id} agent {args.agent} her {her} budget {budget}", flush=True)
    all_ok = True
    for seed in (int(s) for s in args.seeds.split(",")):
        torch.manual_seed(seed)
        t0 = time.perf_counter()
        steps, rates = [], []
        for record in run_one(task, args.agent, seed, budget, her=her):
            if isinstance(record, EvalRecord):
                steps.append(record.step)
                rates.append(record.success_rate)
                print(
                    f"seed {seed} step {record.step:6d} success {record.success_rate:.2f} "
                    f"updates {record.updates} wall {time.perf_counter() - t0:.0f} s",
                    flush=True,
                )
        first = stats.first_reach(steps, rates, TARGET)
        ok = first == first  # not NaN
        all_ok &= ok
        print(
            f"seed {seed}: >= {TARGET:.0%} success "
            + (f"first at step {int(first)}" if ok else f"not reached by {args.steps}")
            + f"; final {rates[-1]:.2f}; {time.perf_counter() - t0:.0f} s",
            flush=True,
        )
    verdict = "reached" if all_ok else "NOT reached"
    print(f"RESULT: {verdict} >= {TARGET:.0%} success within {args.steps} env steps")
    return 0 if all_ok else 1


if __name__ == "__main__":
    sys.exit(main())
