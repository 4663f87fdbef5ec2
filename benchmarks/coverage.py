"""Coverage of the leaderboard's 95% intervals, measured on simulated score matrices with known true values.

    nice -n 19 .venv/bin/python benchmarks/coverage.py [--sims 500] [--resamples 500] [--out FILE]

For every cell of seeds (3, 5, 10) x tasks (1, 3, 12) x per-seed score distribution (normal, skewed:
beta(2, 8), bimodal: a two-component normal mixture), `--sims` independent (seeds, tasks) score matrices
are drawn (and for the probability of improvement a second, baseline matrix), each statistic's 95%
interval is computed by every method of `viac_bench.results.stats.batch_intervals` (the code the
leaderboard runs, batched over the simulations), and coverage is the share of simulations whose interval
holds the true value. Its Monte-Carlo standard error is ``sqrt(c (1 - c) / sims)``.

The distributions live on the normalized scale (most mass in [0, 1]); task j of T is the base distribution
scaled by ``0.75 + 0.5 j / (T - 1)`` and shifted by ``0.2 (j / (T - 1) - 0.5)``, so tasks differ and the
stratification matters. The agent of the probability of improvement is the baseline shifted up by half a
task's standard deviation. True values come from the generating distribution through one large sample per
task (`TRUTH_DRAWS` draws; their Monte-Carlo error, below 1e-3, is far under the intervals' widths): the mean
and median of the task means, the 25% trimmed mean of the equal-weight mixture of the tasks (what the pooled
IQM estimates), the optimality gap ``1 - mean_j E[min(X_j, 1)]``, and ``P(X > Y)`` per task averaged over
tasks.

The bootstrap's resample count only adds noise to each endpoint (it does not move coverage by more than the
Monte-Carlo error at 500), so the benchmark uses 500; the leaderboard prints with
`stats.BOOTSTRAP_RESAMPLES`. The result is a Markdown table (the method chosen per statistic by the rule in
`choose`, and the grid of cells where it reaches `stats.MIN_COVERAGE`) written to `--out`.
"""

from __future__ import annotations

import argparse
import datetime
import functools
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import scipy.stats

from viac_bench.results import stats

Array = stats.Array
TRUTH_DRAWS = 1_000_000
DISTRIBUTIONS = ("normal", "skewed", "bimodal")
METHODS: dict[str, tuple[str, ...]] = {
    s: tuple(m for m in stats.INTERVAL_METHODS if not (s == "median" and m == "t"))
    for s in stats.INTERVAL_STATISTICS
}
#: The seed counts a board has; the default method is chosen on these.
BOARD_SEEDS = (3, 5)


def base_draw(dist: str, rng: np.random.Generator, size: tuple[int, ...]) -> Array:
    if dist == "normal":
        return rng.normal(0.5, 0.2, size)
    if dist == "skewed":
        return rng.beta(2.0, 8.0, size)
    if dist == "bimodal":  # most seeds fail (0.15), some succeed (0.75): a common RL outcome
        hit = rng.random(size) < 0.4
        return np.where(hit, rng.normal(0.75, 0.1, size), rng.normal(0.15, 0.05, size))
    raise ValueError(dist)


def task_maps(tasks: int) -> list[tuple[float, float]]:
    """(scale, shift) of each task."""
    if tasks == 1:
        return [(1.0, 0.0)]
    return [(0.75 + 0.5 * j / (tasks - 1), 0.2 * (j / (tasks - 1) - 0.5)) for j in range(tasks)]


def draw(dist: str, rng: np.random.Generator, sims: int, seeds: int, tasks: int, shift: bool) -> list[Array]:
    """One ``(sims, seeds)`` sample per task; `shift`: the improved agent (half a task's SD higher)."""
    sd = float(np.std(base_draw(dist, np.random.default_rng(99), (200_000,))))
    out = []
    for scale, offset in task_maps(tasks):
        x = base_draw(dist, rng, (sims, seeds)) * scale + offset
        out.append(x + 0.5 * sd * scale if shift else x)
    return out


@functools.cache
def truths(dist: str, tasks: int) -> dict[str, float]:
    """Each statistic's true value under `dist` on `tasks` tasks, from one large sample per task."""
    rng = np.random.default_rng(12345)
    base = draw(dist, rng, 1, TRUTH_DRAWS, tasks, shift=False)
    better = draw(dist, rng, 1, TRUTH_DRAWS, tasks, shift=True)
    cols = [c[0] for c in base]
    means = np.array([c.mean() for c in cols])
    poi = []
    for x, y in zip(better, base, strict=True):
        ys = np.sort(y[0])
        poi.append(np.searchsorted(ys, x[0], side="left").mean() / ys.size)  # continuous: no ties
    return {
        "mean": float(means.mean()),
        "median": float(np.median(means)),
        "iqm": float(scipy.stats.trim_mean(np.concatenate(cols), 0.25)),
        "optimality_gap": float(1.0 - np.mean([np.minimum(c, 1.0).mean() for c in cols])),
        "poi": float(np.mean(poi)),
    }


def chunked(
    sims: int, per_sim: int, run: Callable[[slice], dict[str, Array]], budget: float = 3e7
) -> dict[str, Array]:
    """`run` over slices of the simulations small enough that one holds about `budget` numbers."""
    step = max(1, int(budget // max(per_sim, 1)))
    parts = [run(slice(i, min(i + step, sims))) for i in range(0, sims, step)]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def measure_cell(
    dist: str, seeds: int, tasks: int, sims: int, resamples: int, rng: np.random.Generator
) -> dict[tuple[str, str], float]:
    """Coverage of every (statistic, method) in one cell."""
    truth = truths(dist, tasks)
    base = draw(dist, rng, sims, seeds, tasks, shift=False)
    better = draw(dist, rng, sims, seeds, tasks, shift=True)
    out: dict[tuple[str, str], float] = {}
    for statistic in METHODS:
        samples = [s for pair in zip(better, base, strict=True) for s in pair] if statistic == "poi" else base
        per_sim = resamples * (seeds * seeds * tasks if statistic == "poi" else seeds * tasks)

        def run(part: slice, statistic: str = statistic, samples: list[Array] = samples) -> dict[str, Array]:
            _, ints = stats.batch_intervals(
                [s[part] for s in samples], statistic, METHODS[statistic], rng=rng, resamples=resamples
            )
            t = truth[statistic]
            return {m: (lo <= t) & (t <= hi) for m, (lo, hi) in ints.items()}

        for m, hit in chunked(sims, per_sim, run).items():
            out[statistic, m] = float(hit.mean())  # a NaN interval covers nothing
    return out


def choose(cov: dict[tuple[str, str, int, int, str], float]) -> dict[str, str]:
    """Per statistic, the method that reaches `stats.MIN_COVERAGE` in every distribution in the most
    (seeds, tasks) cells at `BOARD_SEEDS`; among those, the one whose coverage there is closest to 0.95 on
    average (ties: the order of `stats.INTERVAL_METHODS`)."""
    chosen = {}
    for statistic, methods in METHODS.items():

        def score(m: str, statistic: str = statistic) -> tuple[int, float]:
            cells = [(n, t) for n in BOARD_SEEDS for t in stats.COVERAGE_TASKS]
            worst = [min(cov[statistic, m, n, t, d] for d in DISTRIBUTIONS) for n, t in cells]
            covered = sum(w >= stats.MIN_COVERAGE for w in worst)
            dev = np.mean([abs(cov[statistic, m, n, t, d] - 0.95) for n, t in cells for d in DISTRIBUTIONS])
            return (-covered, float(dev))

        chosen[statistic] = min(methods, key=score)
    return chosen


def report(
    cov: dict[tuple[str, str, int, int, str], float], sims: int, resamples: int, command: str, seconds: float
) -> str:
    chosen = choose(cov)
    se = math.sqrt(0.95 * 0.05 / sims)
    lines = [
        "# Coverage of the leaderboard's 95% intervals",
        "",
        "Question: table 3's intervals (stratified percentile bootstrap) looked 2.5-3x narrower than",
        "a t-interval at 3 seeds; how often does each method's nominal 95% interval hold the true",
        "value at the seeds and tasks boards have, and which should the leaderboard print?",
        "",
        f"Method: `benchmarks/coverage.py` (its docstring has the model); {sims} simulated score",
        f"matrices per cell, {resamples} bootstrap resamples each. Monte-Carlo standard error of a",
        f"coverage c: sqrt(c (1 - c) / {sims}), {se:.4f} at c = 0.95; the SE column gives it per row",
        "at its worst cell.",
        f"Run on {datetime.date.today().isoformat()} in {seconds / 60:.1f} min (2-vCPU VM, shared):",
        "",
        "```sh",
        command,
        "```",
        "",
        "Methods: `percentile`, `basic` and `bca` are the stratified bootstrap (each task's runs",
        "resampled on their own); `t` is the statistic's normal-theory interval (mean and optimality",
        "gap: Welch-Satterthwaite t over the per-task means; IQM: the Tukey-McLaughlin trimmed-mean t;",
        "P(improvement): DeLong's variance with a normal quantile). Columns: seeds x tasks; each",
        "entry is normal / skewed / bimodal.",
        "",
    ]
    cells = [(n, t) for n in stats.COVERAGE_SEEDS for t in stats.COVERAGE_TASKS]
    for statistic, methods in METHODS.items():
        lines += [f"## {statistic}", ""]
        lines.append("| method | " + " | ".join(f"{n}x{t}" for n, t in cells) + " | SE (worst) |")
        lines.append("|---|" + "---|" * (len(cells) + 1))
        for m in methods:
            entries, worst_se = [], 0.0
            for n, t in cells:
                cs = [cov[statistic, m, n, t, d] for d in DISTRIBUTIONS]
                worst_se = max(worst_se, *(math.sqrt(c * (1 - c) / sims) for c in cs))
                text = " / ".join(f"{c:.3f}" for c in cs)
                entries.append(f"**{text}**" if min(cs) >= stats.MIN_COVERAGE else text)
            mark = " (chosen)" if chosen[statistic] == m else ""
            lines.append(f"| {m}{mark} | " + " | ".join(entries) + f" | {worst_se:.4f} |")
        lines.append("")
    lines += [
        f"Bold: coverage >= {stats.MIN_COVERAGE} in all three distributions.",
        "",
        "## The leaderboard's choice",
        "",
        f"Rule (`choose`): per statistic, the method that reaches {stats.MIN_COVERAGE} in every",
        f"distribution in the most cells at {' and '.join(map(str, BOARD_SEEDS))} seeds, then the one",
        "closest to 0.95 there on average. Where the chosen method's worst coverage is below it, the",
        'leaderboard prints "too few seeds for a 95% interval" (`stats.DEFAULT_INTERVALS` and',
        "`stats.COVERAGE` hold this table's verdict).",
        "",
        "| statistic | method | worst coverage over the distributions, seeds x tasks |",
        "|---|---|---|",
    ]
    for statistic, m in chosen.items():
        worst = ", ".join(
            f"{n}x{t}: {min(cov[statistic, m, n, t, d] for d in DISTRIBUTIONS):.3f}" for n, t in cells
        )
        lines.append(f"| {statistic} | {m} | {worst} |")
    lines += ["", "As Python, for `viac_bench/results/stats.py`:", "", "```python"]
    # As `ruff format` spells it (double quotes, one entry a line): the block is style-checked with the code.
    pairs = ", ".join(f'"{k}": "{v}"' for k, v in chosen.items())
    lines.append(f"DEFAULT_INTERVALS = {{{pairs}}}")
    lines.append("COVERAGE = {")
    for statistic, m in chosen.items():
        lines.append(f'    "{statistic}": {{')
        for n, t in cells:
            lines.append(
                f"        ({n}, {t}): {round(min(cov[statistic, m, n, t, d] for d in DISTRIBUTIONS), 3)},"
            )
        lines.append("    },")
    lines += ["}", "```", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--sims", type=int, default=500)
    parser.add_argument("--resamples", type=int, default=500)
    parser.add_argument("--seeds", type=int, nargs="*", default=list(stats.COVERAGE_SEEDS))
    parser.add_argument("--tasks", type=int, nargs="*", default=list(stats.COVERAGE_TASKS))
    parser.add_argument("--out", default="benchmarks/results/coverage.md")
    args = parser.parse_args(argv)
    rng = np.random.default_rng(2024)
    cov: dict[tuple[str, str, int, int, str], float] = {}
    start = time.perf_counter()
    for n in args.seeds:
        for t in args.tasks:
            for d in DISTRIBUTIONS:
                cell = measure_cell(d, n, t, args.sims, args.resamples, rng)
                cov |= {(s, m, n, t, d): c for (s, m), c in cell.items()}
                took = time.perf_counter() - start
                print(f"{n} seeds x {t} tasks, {d}: done at {took:.0f}s", file=sys.stderr, flush=True)
    seconds = time.perf_counter() - start
    if set(args.seeds) == set(stats.COVERAGE_SEEDS) and set(args.tasks) == set(stats.COVERAGE_TASKS):
        command = "nice -n 19 .venv/bin/python benchmarks/coverage.py " + " ".join(
            f"--{k} {v}" for k, v in (("sims", args.sims), ("resamples", args.resamples))
        )
        text = report(cov, args.sims, args.resamples, command, seconds)
        Path(args.out).write_text(text, encoding="utf-8")
        print(text)
    else:
        for key, c in sorted(cov.items()):
            print(key, f"{c:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
