"""Fidelity: our td3 and sac against Stable-Baselines3's TD3 and SAC with the same hyperparameters.

    pip install -e 'agents[bench]'
    python benchmarks/fidelity.py [--impls ours-td3,ours-sac,sb3-td3,sb3-sac] [--seeds 5] [--jobs 2]
    python benchmarks/fidelity.py --report        # only print the table from the stored results

Tasks and budgets: Pendulum-v1 15k env steps, InvertedPendulum-v5 30k env steps (the `classic` suite's
specs, so both libraries see the same wrapped env); `--seeds-of TASK:ALGO=N` runs more seeds of one cell.
Hyperparameters: our defaults (the paper's, `viac_bench_agents.config`) given to SB3 explicitly (256-256
nets, lr 3e-4, batch 256, gamma 0.99, polyak 0.005; TD3: policy delay 2, target noise 0.2 clipped at 0.5,
Gaussian exploration noise 0.1; SAC: automatic temperature, target entropy -|A|), one update per env step, and
1000 random-action steps before learning (both libraries), since the default 1e4 would leave Pendulum only 5k
updates.

Evaluation: every `EVAL_EVERY` env steps (after that step's update) the deterministic policy plays 10
episodes on a separate env whose episodes are seeded as in `viac_bench.run.loop` (the same initial states for
both libraries and at every evaluation). Each run stores its whole curve. A seed's score is the mean of its
last `--last-k` evaluations (default 5: the last 4000 env steps), which is less sensitive than the final
evaluation alone to one transient dip at the scored step.

Each run writes one JSON file under --out, so an interrupted benchmark resumes where it stopped and the two
libraries can be run at different times. The table prints, per task and algorithm, the mean +- SEM over
seeds of both libraries' scores, the difference (ours - SB3) with its 95% Welch interval, the two-sided
p-value of Welch's t-test, Hedges' g (the difference in pooled standard deviations, small-sample
corrected) and, since some scores are bimodal (a pole held or dropped), the two-sided Mann-Whitney U
p-value.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from viac_bench.envs import make_env

os.environ.setdefault("MUJOCO_GL", "egl")

TASKS: dict[str, int] = {"classic/Pendulum-v1": 15_000, "classic/InvertedPendulum-v1": 30_000}
ALGOS = ("td3", "sac")
IMPLS = ("ours-td3", "ours-sac", "sb3-td3", "sb3-sac")
#: Our agents with `precision=bf16` (bf16 autocast in the update); run only when named in --impls, and
#: reported in rows of their own against the same SB3 runs.
BF16_IMPLS = ("oursbf16-td3", "oursbf16-sac")
SPEC_OF_LIB = {"ours": "{algo}", "oursbf16": "{algo}:precision=bf16"}
LEARNING_STARTS = 1_000
EVAL_EVERY = 1_000
EVAL_EPISODES = 10
LAST_K = 5


def _run_ours(algo: str, task_id: str, steps: int, seed: int, eval_every: int) -> dict[str, Any]:
    """One of our runs through the runner's worker path (`viac_bench.run.worker.execute_job`: the code every
    `viac-bench run` executes, with its divergence checks), keeping every evaluation."""
    import tempfile

    from viac_bench.contracts import Budget
    from viac_bench.core import agentspec, registry
    from viac_bench.run.events import Evaluated, Finished
    from viac_bench.run.plan import RunOptions, grid
    from viac_bench.run.worker import execute_job

    task = registry.get_task(task_id)
    budget = Budget(steps, eval_every, EVAL_EPISODES, 1, learning_starts=LEARNING_STARTS)
    (spec,) = grid("classic", [task], [agentspec.parse(algo)], [seed], lambda t: budget)
    events: list[Any] = []
    with tempfile.TemporaryDirectory() as ckpt:
        execute_job(spec, RunOptions(checkpoint_dir=Path(ckpt), torch_threads=1), events.append)
    finished = [e for e in events if isinstance(e, Finished)]
    if not finished or finished[-1].status != "completed":
        raise RuntimeError(f"{algo} {task_id} seed {seed} did not complete: {finished}")
    evals = [e.record for e in events if isinstance(e, Evaluated)]
    return {
        "curve": [{"step": e.step, "returns": e.returns, "mean_return": e.mean_return} for e in evals],
        "q_bias": evals[-1].q_bias,
    }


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


def _run_sb3(algo: str, task_id: str, steps: int, seed: int, eval_every: int) -> dict[str, Any]:
    import numpy as np

    from viac_bench.core import registry
    from viac_bench.run.loop import eval_reset_seed

    task = registry.get_task(task_id)
    model = sb3_model(algo, make_env(task, seed), steps, seed)
    eval_env = make_env(task, eval_reset_seed(seed, 0))
    curve = []
    while model.num_timesteps < steps:
        # learn() in chunks continues the same episode, buffer and counters (reset_num_timesteps=False);
        # it returns after the chunk's last env step and that step's update, as our loop evaluates.
        chunk = min(eval_every - model.num_timesteps % eval_every, steps - model.num_timesteps)
        model.learn(total_timesteps=chunk, reset_num_timesteps=model.num_timesteps == 0)
        returns = []
        for k in range(EVAL_EPISODES):
            obs, _ = eval_env.reset(seed=eval_reset_seed(seed, k))
            total, done = 0.0, False
            while not done:
                action, _ = model.predict(obs, deterministic=True)
                obs, r, terminated, truncated, _ = eval_env.step(action)
                total += float(r)
                done = terminated or truncated
            returns.append(total)
        curve.append(
            {"step": model.num_timesteps, "returns": returns, "mean_return": float(np.mean(returns))}
        )
    return {"curve": curve, "q_bias": None}


def _job(args: tuple[str, str, int, int, str, int]) -> str:
    impl, task_id, steps, seed, out, eval_every = args
    path = _path(out, impl, task_id, seed)
    lock = path.with_suffix(".lock")
    if not _claim(lock):  # several invocations may share --out: a run another one has claimed is skipped
        return f"{impl:12s} {task_id:30s} seed {seed}: skipped, claimed by another process ({lock.name})"
    try:
        return _claimed_job(impl, task_id, steps, seed, eval_every, path)
    finally:
        lock.unlink(missing_ok=True)


def _claim(lock: Path) -> bool:
    """Claim a run: a lock file holding this process's id. A lock whose process is gone (a run killed or
    crashed mid-way) is stale and claimed again."""
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            try:
                owner = int(lock.read_text() or "0")
            except (OSError, ValueError):
                owner = 0
            if owner and _alive(owner):
                return False
            lock.unlink(missing_ok=True)  # stale: its process is gone
            continue
        with os.fdopen(fd, "w") as f:
            f.write(str(os.getpid()))
        return True
    return False


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def _claimed_job(impl: str, task_id: str, steps: int, seed: int, eval_every: int, path: Path) -> str:
    if path.exists():
        return f"{impl:12s} {task_id:30s} seed {seed}: already done"
    import torch

    torch.set_num_threads(1)
    lib, algo = impl.split("-")
    t0 = time.perf_counter()
    if lib == "sb3":
        result = _run_sb3(algo, task_id, steps, seed, eval_every)
    else:
        result = _run_ours(SPEC_OF_LIB[lib].format(algo=algo), task_id, steps, seed, eval_every)
    wall = time.perf_counter() - t0
    result.update(
        impl=impl,
        task=task_id,
        steps=steps,
        seed=seed,
        eval_every=eval_every,
        final_return=result["curve"][-1]["mean_return"],
        wall_s=wall,
        steps_per_s=steps / wall,
    )
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=1))
    tmp.replace(path)
    return f"{impl:12s} {task_id:30s} seed {seed}: final return {result['final_return']:9.2f}  ({wall:.0f} s)"


def _path(out: str, impl: str, task_id: str, seed: int) -> Path:
    return Path(out) / f"{impl}__{task_id.replace('/', '_')}__{seed}.json"


# --- statistics (pure functions of the per-seed scores) ---------------------------------------------


def seed_score(curve: Sequence[dict[str, Any]], last_k: int) -> float:
    """A run's score: the mean of its last `last_k` evaluations' mean returns."""
    if len(curve) < last_k:
        raise ValueError(f"a curve of {len(curve)} evaluations has no last {last_k}")
    tail = curve[-last_k:]
    return sum(e["mean_return"] for e in tail) / last_k


def mean_sem(values: Sequence[float]) -> tuple[float, float]:
    n = len(values)
    mean = sum(values) / n
    if n < 2:
        return mean, float("nan")
    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
    return mean, sd / math.sqrt(n)


def compare(ours: Sequence[float], theirs: Sequence[float]) -> dict[str, float]:
    """Two samples of per-seed scores: the difference of means (ours - theirs) with its 95% Welch
    interval, Welch's two-sided p-value, Hedges' g, and the two-sided Mann-Whitney U p-value.

    Where both samples are constant the difference is exact (interval of width 0, p and g undefined: nan)."""
    from scipy import stats

    n1, n2 = len(ours), len(theirs)
    m1, m2 = sum(ours) / n1, sum(theirs) / n2
    v1 = sum((x - m1) ** 2 for x in ours) / (n1 - 1)
    v2 = sum((x - m2) ** 2 for x in theirs) / (n2 - 1)
    diff, se2 = m1 - m2, v1 / n1 + v2 / n2
    nan = float("nan")
    if se2 == 0:
        return {"diff": diff, "low": diff, "high": diff, "welch_p": nan, "hedges_g": nan, "mwu_p": nan}
    df = se2**2 / ((v1 / n1) ** 2 / (n1 - 1) + (v2 / n2) ** 2 / (n2 - 1))  # Welch-Satterthwaite
    half = float(stats.t.ppf(0.975, df)) * math.sqrt(se2)
    pooled = math.sqrt(((n1 - 1) * v1 + (n2 - 1) * v2) / (n1 + n2 - 2))
    g = diff / pooled * (1 - 3 / (4 * (n1 + n2) - 9))  # Hedges' small-sample correction of Cohen's d
    return {
        "diff": diff,
        "low": diff - half,
        "high": diff + half,
        "welch_p": float(stats.ttest_ind(ours, theirs, equal_var=False).pvalue),
        "hedges_g": g,
        "mwu_p": float(stats.mannwhitneyu(ours, theirs, alternative="two-sided").pvalue),
    }


def load_scores(out: str, impl: str, task_id: str, last_k: int) -> tuple[list[int], list[float], list[float]]:
    """(seeds, scores, wall seconds) of every stored run of `impl` on `task_id`, by seed."""
    seeds, scores, walls = [], [], []
    for p in sorted(Path(out).glob(f"{impl}__{task_id.replace('/', '_')}__*.json")):
        r = json.loads(p.read_text())
        if "curve" not in r:
            raise SystemExit(f"{p}: a run stored without its curve (made before curves were kept); rerun it")
        seeds.append(int(r["seed"]))
        scores.append(seed_score(r["curve"], last_k))
        walls.append(float(r["wall_s"]))
    order = sorted(range(len(seeds)), key=seeds.__getitem__)
    return [seeds[i] for i in order], [scores[i] for i in order], [walls[i] for i in order]


def report(out: str, last_k: int = LAST_K) -> str:
    lines = [
        f"score per seed: mean return of its last {last_k} evaluations ({EVAL_EPISODES} deterministic "
        f"episodes each); mean +- SEM over seeds; diff = ours - SB3 with its 95% Welch interval",
        "",
        f"{'task':28s} {'algo':9s} {'ours':>22s} {'SB3':>22s} {'diff [95% CI]':>28s} {'Welch p':>7s} "
        f"{'g':>6s} {'MWU p':>6s} {'ours s':>7s} {'SB3 s':>6s}",
    ]
    per_seed = []
    for task_id in TASKS:
        for algo in ALGOS:
            for mine in SPEC_OF_LIB:
                seeds, ours, ow = load_scores(out, f"{mine}-{algo}", task_id, last_k)
                sseeds, sb3, sw = load_scores(out, f"sb3-{algo}", task_id, last_k)
                if not ours:
                    continue  # a variant not run: no row
                label = algo if mine == "ours" else f"{algo}/{mine.removeprefix('ours')}"
                per_seed.append((task_id, label, seeds, ours, sseeds, sb3))

                def cell(v: list[float]) -> str:
                    if not v:
                        return "-"
                    m, s = mean_sem(v)
                    return f"{m:7.1f} +- {s:5.1f} (n={len(v)})"

                ci, welch, g, mwu = "-", "-", "-", "-"
                if len(ours) >= 2 and len(sb3) >= 2:
                    c = compare(ours, sb3)
                    ci = f"{c['diff']:7.1f} [{c['low']:7.1f}, {c['high']:7.1f}]"
                    welch, g, mwu = (f"{c[k]:.2f}" for k in ("welch_p", "hedges_g", "mwu_p"))
                ot = f"{sum(ow) / len(ow):.0f}" if ow else "-"
                st = f"{sum(sw) / len(sw):.0f}" if sw else "-"
                lines.append(
                    f"{task_id:28s} {label:9s} {cell(ours):>22s} {cell(sb3):>22s} {ci:>28s} {welch:>7s} "
                    f"{g:>6s} {mwu:>6s} {ot:>7s} {st:>6s}"
                )
    lines += ["", "per seed (seed: score):"]
    for task_id, label, seeds, ours, sseeds, sb3 in per_seed:
        for lib, ss, vs in (("ours", seeds, ours), ("SB3", sseeds, sb3)):
            text = ", ".join(f"{s}: {v:.1f}" for s, v in zip(ss, vs, strict=True))
            lines.append(f"{task_id:28s} {label:9s} {lib:4s} {text}")
    return "\n".join(lines)


def _seed_counts(default: int, given: Sequence[str]) -> dict[tuple[str, str], int]:
    """Seeds per (task, algo): `default`, or N where `--seeds-of TASK:ALGO=N` says so."""
    counts = {(t, a): default for t in TASKS for a in ALGOS}
    for item in given:
        cell, eq, n = item.rpartition("=")
        task_id, _, algo = cell.rpartition(":")
        if not eq or (task_id, algo) not in counts or not n.isdigit():
            raise SystemExit(
                f"--seeds-of {item!r}: expected TASK:ALGO=N with TASK in {list(TASKS)}, ALGO in {ALGOS}"
            )
        counts[(task_id, algo)] = int(n)
    return counts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--impls", default=",".join(IMPLS), help=f"comma-separated subset of {IMPLS + BF16_IMPLS}"
    )
    parser.add_argument("--tasks", default=",".join(TASKS))
    parser.add_argument("--seeds", type=int, default=5, help="seeds per cell (0 .. N-1)")
    parser.add_argument(
        "--seeds-of", action="append", default=[], metavar="TASK:ALGO=N", help="more seeds for one cell"
    )
    parser.add_argument("--only-seeds", help="comma-separated subset of the seeds to run (to split the work)")
    parser.add_argument(
        "--steps", type=int, help="override every task's env steps (a quick check of the script)"
    )
    parser.add_argument("--eval-every", type=int, default=EVAL_EVERY)
    parser.add_argument("--last-k", type=int, default=LAST_K, help="evaluations a seed's score averages")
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
        counts = _seed_counts(args.seeds, args.seeds_of)
        only = {int(x) for x in args.only_seeds.split(",")} if args.only_seeds else None
        jobs = [
            (impl, task_id, args.steps or TASKS[task_id], seed, args.out, args.eval_every)
            for task_id in args.tasks.split(",")
            for impl in impls
            for seed in range(counts[(task_id, impl.split("-")[1])])
            if (only is None or seed in only) and not _path(args.out, impl, task_id, seed).exists()
        ]
        jobs.sort(key=lambda j: j[3])  # seed-major: every cell gains its seeds at the same pace
        print(f"{len(jobs)} runs to do with {args.jobs} processes", flush=True)
        if args.jobs == 1:
            for j in jobs:
                print(_job(j), flush=True)
        else:
            import multiprocessing as mp

            with mp.get_context("spawn").Pool(args.jobs, maxtasksperchild=1) as pool:
                for line in pool.imap_unordered(_job, jobs):
                    print(line, flush=True)
    print(report(args.out, args.last_k), flush=True)


if __name__ == "__main__":
    main()
