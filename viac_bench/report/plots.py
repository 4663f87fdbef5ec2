"""The leaderboard's plots, PNG through matplotlib's Agg backend (no display needed, safe in workers).

Each function draws one figure from a `Board` and returns it; `make_plots` renders them as PNG and writes
them to a folder (for Markdown to link) or keeps them in memory (for HTML to embed). An agent has one color
and line style in every figure (`agent_styles`).
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from viac_bench.report.data import Board
from viac_bench.report.render import Plot
from viac_bench.report.tables import REACH_LEVELS
from viac_bench.results import stats

if TYPE_CHECKING:
    from matplotlib.figure import Figure

#: Points of the common x axis (fraction of each task's training budget) for the aggregate curve.
GRID = np.linspace(0.0, 1.0, 21)


def _pyplot():  # imported here: `viac-bench` without `leaderboard` never pays for matplotlib
    # lazy: matplotlib, imported only when plots are drawn
    import matplotlib

    matplotlib.use("Agg")
    # lazy: matplotlib, imported only when plots are drawn
    import matplotlib.pyplot as plt

    return plt


def agent_styles(agents: Sequence[str]) -> dict[str, dict[str, str]]:
    """One color and line style per agent, the same in every plot and every panel (matplotlib's color cycle
    restarts on each axis and skips nothing, so a panel without some agent's runs would shift the others'
    colors away from the legend): its ten colors, then again dashed, dotted and dash-dotted."""
    dashes = ("-", "--", ":", "-.")
    return {a: {"color": f"C{i % 10}", "linestyle": dashes[(i // 10) % 4]} for i, a in enumerate(agents)}


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    _pyplot().close(fig)
    return buf.getvalue()


def plain(text: str) -> str:
    """A name from the store as matplotlib text, shown as written: matplotlib reads a pair of `$` as
    mathtext (and fails on a lone one), so every `$` is escaped; nothing else in plain text is special."""
    return text.replace("$", r"\$")


def steps_formatter():
    """Env-step ticks in engineering notation (2.5k, 20k, 3M): full numbers crowd one another on a task's x
    axis once they pass five digits. matplotlib's own formatter, imported with matplotlib."""
    _pyplot()
    # lazy: matplotlib, imported only when plots are drawn
    from matplotlib.ticker import EngFormatter

    return EngFormatter(sep="")


def _label(board: Board, agent: str) -> str:
    """The agent's legend label, flagged when it lacks tasks (its curve averages over fewer of them)."""
    missing = len(board.missing_tasks(agent))
    return plain(agent) + (f" ({len(board.tasks) - missing}/{len(board.tasks)} tasks)" if missing else "")


def _band(ax, x: np.ndarray, rows: np.ndarray, label: str, style: dict[str, str]) -> None:
    """Mean +- SEM over the rows (runs) of `rows` at each x, ignoring NaN."""
    ms = [stats.mean_sem(rows[:, i]) for i in range(rows.shape[1])]
    mean = np.array([m.mean for m in ms])
    sem = np.nan_to_num(np.array([m.sem for m in ms]))
    ax.plot(x, mean, label=label, **style)
    ax.fill_between(x, mean - sem, mean + sem, color=style["color"], alpha=0.2)


def learning_curves(board: Board) -> Figure:
    """One panel per task: each agent's mean +- SEM over seeds at every evaluation; one legend for all."""
    plt = _pyplot()
    styles = agent_styles(board.agents)
    n = len(board.tasks)
    cols = min(n, 3)
    # constrained layout keeps a row's x labels clear of the titles of the row below
    fig, axes = plt.subplots(
        math.ceil(n / cols),
        cols,
        figsize=(5 * cols, 3.6 * math.ceil(n / cols)),
        squeeze=False,
        layout="constrained",
    )
    for ax, task in zip(axes.flat, board.tasks, strict=False):
        metric = board.info[task].metric
        for a in board.agents:
            steps, rows = board.curves(a, task, metric)
            if len(rows):
                _band(ax, steps, rows, plain(a), styles[a])
        if metric == "success":  # the levels whose first-reach times table 4 reports
            for level in REACH_LEVELS:
                ax.axhline(level, color="gray", linestyle=":", linewidth=0.8)
        ax.set_title(plain(task), fontsize=9)
        ax.set_xlabel("env steps")
        ax.xaxis.set_major_formatter(steps_formatter())
        ax.set_ylabel("success rate" if metric == "success" else "return")
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    # every agent that has a curve on some task, in the board's order, though the first panel may lack it
    handles = {
        h.get_label(): h for ax in axes.flat for h in ax.get_lines() if not h.get_label().startswith("_")
    }
    shown = [plain(a) for a in board.agents if plain(a) in handles]
    axes.flat[0].legend([handles[x] for x in shown], shown, fontsize=7)
    fig.suptitle("Learning curves (mean \u00b1 SEM over seeds)")
    return fig


def aggregate_curve(board: Board) -> Figure:
    """Normalized score against the fraction of each task's budget, averaged over tasks per seed."""
    plt = _pyplot()
    styles = agent_styles(board.agents)
    fig, ax = plt.subplots(figsize=(6, 4))
    for a in board.agents:
        seeds = board.seeds(a)
        cube = np.full((len(seeds), len(board.tasks), GRID.size), np.nan)
        for r in board.runs:
            if r.agent != a or r.curve.steps.size == 0:
                continue
            j = board.tasks.index(r.task)
            total = float(r.row.budget.get("steps") or r.curve.steps[-1])
            score = board.maps[j](r.curve.score(board.info[r.task].metric))
            ok = np.isfinite(score)
            if ok.any():
                x = r.curve.steps[ok] / total
                inside = (x[0] - 1e-9 <= GRID) & (x[-1] + 1e-9 >= GRID)  # no extrapolation
                cube[seeds.index(r.seed), j] = np.where(inside, np.interp(GRID, x, score[ok]), np.nan)
        have = [j for j in range(len(board.tasks)) if np.isfinite(cube[:, j]).any()]
        per_seed = cube[:, have].mean(axis=1)  # NaN unless the seed has every task at that point
        _band(ax, GRID, per_seed, _label(board, a), styles[a])
    ax.set_xlabel("fraction of the training budget")
    ax.set_ylabel(f"normalized score ({board.normalize})")
    ax.set_title("Aggregate normalized score (mean over tasks; \u00b1 SEM over seeds)", fontsize=9)
    ax.legend(fontsize=7)
    return fig


def performance_profiles(board: Board) -> Figure:
    plt = _pyplot()
    styles = agent_styles(board.agents)
    mats = {a: board.normalized_finals(a) for a in board.agents}
    finite = np.concatenate([m[np.isfinite(m)] for m in mats.values()] or [np.zeros(1)])
    taus = np.linspace(min(0.0, finite.min()), max(1.0, finite.max()), 101)
    fig, ax = plt.subplots(figsize=(6, 4))
    for a, m in mats.items():
        ax.plot(taus, stats.performance_profile(m, taus), label=_label(board, a), **styles[a])
    ax.set_xlabel("normalized score \u03c4")
    ax.set_ylabel("fraction of runs with score > \u03c4")
    ax.set_title("Performance profiles (final scores)", fontsize=9)
    ax.legend(fontsize=7)
    return fig


def improvement_bars(board: Board) -> Figure | None:
    pairs = [(a, b) for a, b in board.baselines.items() if b is not None]
    if not pairs:
        return None
    plt = _pyplot()
    ests = [
        stats.probability_of_improvement(board.normalized_finals(a), board.normalized_finals(b))
        for a, b in pairs
    ]
    fig, ax = plt.subplots(figsize=(6, 0.5 * len(pairs) + 1.5))
    y = np.arange(len(pairs))
    val = np.array([e.value for e in ests])
    err = np.array([[e.value - e.low, e.high - e.value] for e in ests]).T
    ax.barh(y, val, color="tab:blue", alpha=0.7)
    # no whisker where table 3 prints no interval (too few seeds): a zero-width one would read as certainty
    has = np.isfinite(err).all(axis=0)
    if has.any():
        ax.errorbar(val[has], y[has], xerr=err[:, has], fmt="none", ecolor="black", capsize=3)
    labels = [
        plain(f"P({a} > {b})") + ("" if ok else "\n(no interval: too few seeds)")
        for (a, b), ok in zip(pairs, has, strict=True)
    ]
    ax.axvline(0.5, color="gray", linestyle="--")
    ax.set_yticks(y, labels, fontsize=7)
    ax.set_xlim(0, 1)
    ax.set_xlabel("probability of improvement (95% interval where the seeds allow one, table 3)")
    return fig


def make_plots(board: Board, folder: Path | None) -> list[Plot]:
    """Every plot, written as ``folder/<name>.png`` when a folder is given."""
    made = [
        ("learning_curves", "Learning curves per task", learning_curves(board)),
        ("aggregate_curve", "Aggregate normalized score over training", aggregate_curve(board)),
        ("performance_profiles", "Performance profiles", performance_profiles(board)),
        (
            "probability_of_improvement",
            "Probability of improvement over the baseline",
            improvement_bars(board),
        ),
    ]
    out: list[Plot] = []
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
    for name, caption, fig in made:
        if fig is None:
            continue
        png = _png(fig)
        path = None
        if folder is not None:
            path = folder / f"{name}.png"
            path.write_bytes(png)
        out.append((name, caption, png, path))
    return out
