"""Fidelity: our td3 and sac against Stable-Baselines3's TD3 and SAC with the same hyperparameters.

    pip install -e 'agents[bench]'
    python benchmarks/fidelity.py [--impls ours-td3,ours-sac,sb3-td3,sb3-sac] [--seeds 5] [--jobs 2]
    python benchmarks/fidelity.py --report        # only print the table from the stored results

Tasks and budgets: Pendulum-v1 15k env steps, InvertedPendulum-v5 30k env steps (the `classic` suite's
specs, so both libraries see the same wrapped env). Hyperparameters: our defaults (DESIGN.md section 3)
given to SB3 explicitly (256-256 nets, lr 3e-4, batch 256, gamma 0.99, polyak 0.005; TD3: policy delay 2,
target noise 0.2 clipped at 0.5, Gaussian exploration noise 0.1; SAC: automatic temperature, target entropy
-|A|), one update per env step, and 1000 random-action steps before learning (both libraries), since the
default 1e4 would leave Pendulum only 5k updates. The final policy is evaluated deterministically for 10
episodes on a separate env whose episodes are seeded as in `viac_bench.loop` (the same initial states for
both libraries).

Each run writes one JSON file under --out, so an interrupted benchmark resumes where it stopped and the two
libraries can be run at different times. The table prints the mean +- SEM over seeds of the final
evaluation return, SB3's 95% t-interval of the mean, whether our mean lies inside it, and the p-value of
Welch's two-sample t-test (ours vs SB3; uses scipy when installed), which also counts our own spread.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

TASKS: dict[str, int] = {"classic/Pendulum-v1": 15_000, "classic/InvertedPendulum-v1": 30_000}
IMPLS = ("ours-td3", "ours-sac", "sb3-td3", "sb3-sac")
#: Our agents with `precision=bf16` (bf16 autocast in the update); run only when named in --impls, and
#: reported in rows of their own against the same SB3 runs.
BF16_IMPLS = ("oursbf16-td3", "oursbf16-sac")
SPEC_OF_LIB = {"ours": "{algo}", "oursbf16": "{algo}:precision=bf16"}
LEARNING_STARTS = 1_000
EVAL_EPISODES = 10
# Student's t quantile 0.975 by degrees of freedom (n - 1), for the 95% interval of a mean of n seeds.
T975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262}


def _run_ours(algo: str, task_id: str, steps: int, seed: int) -> dict[str, Any]:
    """One of our runs through the runner's worker path (`viac_bench.runner.execute_run`: the code every
    `viac-bench run` executes, with its divergence checks), keeping the final evaluation."""
    import tempfile

    from viac_bench import agentspec, registry
    from viac_bench.api import Budget
    from viac_bench.runner import Evaluated, Finished, RunOptions, execute_run, grid

    task = registry.get_task(task_id)
    budget = Budget(steps, steps, EVAL_EPISODES, 1, learning_starts=LEARNING_STARTS)
    (spec,) = grid("classic", [task], [agentspec.parse(algo)], [seed], lambda t: budget)
    events: list[Any] = []
    with tempfile.TemporaryDirectory() as ckpt:
        execute_run(spec, RunOptions(checkpoint_dir=Path(ckpt), torch_threads=1), events.append)
    finished = [e for e in events if isinstance(e, Finished)]
    if not finished or finished[-1].status != "completed":
        raise RuntimeError(f"{algo} {task_id} seed {seed} did not complete: {finished}")
    last = [e.record for e in events if isinstance(e, Evaluated)][-1]
    return {"returns": last.returns, "final_return": last.mean_return, "q_bias": last.q_bias}


def sb3_model(algo: str, env: Any, steps: int, seed: int, learning_starts: int = LEARNING_STARTS) -> Any:
    """SB3's TD3 or SAC on `env` with our defaults given explicitly (this module's docstring); the one SB3
    configuration every benchmark comparing against SB3 uses (also benchmarks/throughput.py)."""
    import numpy as np
    from stable_baselines3 import SAC, TD3
    from stable_baselines3.common.noise import NormalActionNoise

    common: dict[str, Any] = dict(
        learning_rate=3e-4,
        buffer_size=steps,
        learning_starts=learning_starts,
        batch_size=256,
        tau=0.005,
        gamma=0.99,
        train_freq=1,
        gradient_steps=1,
        policy_kwargs=dict(net_arch=[256, 256]),
        seed=seed,
        device="cpu",
        verbose=0,
    )
    act_dim = env.action_space.shape[0]
    if algo == "td3":
        return TD3(
            "MlpPolicy",
            env,
            action_noise=NormalActionNoise(np.zeros(act_dim), 0.1 * np.ones(act_dim)),
            policy_delay=2,
            target_policy_noise=0.2,
            target_noise_clip=0.5,
            **common,
        )
    return SAC("MlpPolicy", env, ent_coef="auto", target_entropy="auto", **common)


def _run_sb3(algo: str, task_id: str, steps: int, seed: int) -> dict[str, Any]:
    import numpy as np

    from viac_bench import registry
    from viac_bench.loop import eval_reset_seed

    task = registry.get_task(task_id)
    model = sb3_model(algo, task.make(seed), steps, seed)
    model.learn(total_timesteps=steps)

    eval_env = task.make(eval_reset_seed(seed, 0))
    returns = []
    for k in range(EVAL_EPISODES):
        obs, _ = eval_env.reset(seed=eval_reset_seed(seed, k))
        total, done = 0.0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, r, terminated, truncated, _ = eval_env.step(action)
            total += r
            done = terminated or truncated
        returns.append(total)
    return {"returns": returns, "final_return": float(np.mean(returns)), "q_bias": None}


def _job(args: tuple[str, str, int, int, str]) -> str:
    impl, task_id, steps, seed, out = args
    path = _path(out, impl, task_id, seed)
    lock = path.with_suffix(".lock")
    try:  # several invocations may share --out: a run another one has claimed is skipped
        os.close(os.open(lock, os.O_CREAT | os.O_EXCL))
    except FileExistsError:
        return f"{impl:9s} {task_id:30s} seed {seed}: skipped, claimed by another process ({lock.name})"
    if path.exists():
        lock.unlink()
        return f"{impl:9s} {task_id:30s} seed {seed}: already done"
    import torch

    torch.set_num_threads(1)
    lib, algo = impl.split("-")
    t0 = time.perf_counter()
    if lib == "sb3":
        result = _run_sb3(algo, task_id, steps, seed)
    else:
        result = _run_ours(SPEC_OF_LIB[lib].format(algo=algo), task_id, steps, seed)
    wall = time.perf_counter() - t0
    result.update(impl=impl, task=task_id, steps=steps, seed=seed, wall_s=wall, steps_per_s=steps / wall)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=1))
    tmp.replace(path)
    lock.unlink()
    return f"{impl:9s} {task_id:30s} seed {seed}: final return {result['final_return']:9.2f}  ({wall:.0f} s)"


def _path(out: str, impl: str, task_id: str, seed: int) -> Path:
    return Path(out) / f"{impl}__{task_id.replace('/', '_')}__{seed}.json"


def _stats(values: list[float]) -> tuple[float, float]:
    n = len(values)
    mean = sum(values) / n
    if n < 2:
        return mean, float("nan")
    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
    return mean, sd / math.sqrt(n)


def report(out: str, seeds: int) -> str:
    lines = [
        f"final evaluation return, mean +- SEM over seeds ({EVAL_EPISODES} deterministic episodes per seed)",
        "",
        f"{'task':30s} {'algo':8s} {'ours':>20s} {'SB3':>20s} {'SB3 95% CI':>22s} {'inside':>7s} "
        f"{'Welch p':>7s} {'ours s/run':>10s} {'SB3 s/run':>9s}",
    ]
    rows = [(task_id, algo, mine) for task_id in TASKS for algo in ("td3", "sac") for mine in SPEC_OF_LIB]
    for task_id, algo, mine in rows:
        if mine != "ours" and not any(
            _path(out, f"{mine}-{algo}", task_id, s).exists() for s in range(seeds)
        ):
            continue  # a variant not run: no row
        cells: dict[str, tuple[list[float], list[float]]] = {}
        for lib in (mine, "sb3"):
            rets, walls = [], []
            for seed in range(seeds):
                p = _path(out, f"{lib}-{algo}", task_id, seed)
                if p.exists():
                    r = json.loads(p.read_text())
                    rets.append(r["final_return"])
                    walls.append(r["wall_s"])
            cells[lib] = (rets, walls)
        (ours, ow), (sb3, sw) = cells[mine], cells["sb3"]

        def fmt(v: list[float]) -> str:
            if not v:
                return "-"
            m, s = _stats(v)
            return f"{m:8.1f} +- {s:6.1f} (n={len(v)})"

        ci, inside = "-", "-"
        if len(sb3) >= 2 and ours:
            m, s = _stats(sb3)
            half = T975.get(len(sb3) - 1, 1.96) * s
            ci = f"[{m - half:8.1f}, {m + half:8.1f}]"
            inside = "yes" if m - half <= _stats(ours)[0] <= m + half else "NO"
        welch = "-"
        if len(sb3) >= 2 and len(ours) >= 2:
            try:
                from scipy.stats import ttest_ind

                welch = f"{ttest_ind(ours, sb3, equal_var=False).pvalue:.2f}"
            except ImportError:
                pass
        ot = f"{sum(ow) / len(ow):.0f}" if ow else "-"
        st = f"{sum(sw) / len(sw):.0f}" if sw else "-"
        label = algo if mine == "ours" else f"{algo}/{mine.removeprefix('ours')}"
        lines.append(
            f"{task_id:30s} {label:8s} {fmt(ours):>20s} {fmt(sb3):>20s} {ci:>22s} {inside:>7s} "
            f"{welch:>7s} {ot:>10s} {st:>9s}"
        )
        incomplete = len(ours) < seeds or len(sb3) < seeds
        if incomplete:
            lines[-1] += "  (incomplete)"
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--impls", default=",".join(IMPLS), help=f"comma-separated subset of {IMPLS}")
    parser.add_argument("--tasks", default=",".join(TASKS))
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--only-seeds", help="comma-separated subset of the seeds to run (to split the work)")
    parser.add_argument("--jobs", type=int, default=2, help="processes at once (one torch thread each)")
    parser.add_argument("--out", default="benchmarks/results/fidelity")
    parser.add_argument("--report", action="store_true", help="only print the table of stored results")
    args = parser.parse_args()
    Path(args.out).mkdir(parents=True, exist_ok=True)
    if not args.report:
        impls = [i for i in args.impls.split(",") if i]
        unknown = sorted(set(impls) - set(IMPLS) - set(BF16_IMPLS))
        if unknown:
            parser.error(f"unknown --impls {unknown}; valid: {', '.join(IMPLS + BF16_IMPLS)}")
        seeds = [int(x) for x in args.only_seeds.split(",")] if args.only_seeds else range(args.seeds)
        jobs = [
            (impl, task_id, TASKS[task_id], seed, args.out)
            for seed in seeds
            for task_id in args.tasks.split(",")
            for impl in impls
            if not _path(args.out, impl, task_id, seed).exists()
        ]
        print(f"{len(jobs)} runs to do with {args.jobs} processes", flush=True)
        if args.jobs == 1:
            for j in jobs:
                print(_job(j), flush=True)
        else:
            import multiprocessing as mp

            with mp.get_context("spawn").Pool(args.jobs, maxtasksperchild=1) as pool:
                for line in pool.imap_unordered(_job, jobs):
                    print(line, flush=True)
    print(report(args.out, args.seeds), flush=True)


if __name__ == "__main__":
    main()
