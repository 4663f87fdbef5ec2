"""The leaderboard's tables, each computed from a `Board` into display cells and plain records.

A `Table` carries both forms: `rows` of `Cell`s (text, bold, best mark) for Markdown and HTML, and
`records` (one dict of raw numbers per row of data) for CSV and JSON. Renderers never compute; builders
never format for one output only.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from viac_bench.core import agentspec
from viac_bench.core.agentspec import PAPER_CODE_NOTE, paper_code_alias
from viac_bench.learning.her import VARIANT_SEP
from viac_bench.report.data import CENTRALIZED_NOTE, Array, Board, Curve, Run, split_spec
from viac_bench.results import stats

#: The default significance level of the per-cell test against the baseline (`Board.alpha` is the one used).
ALPHA = stats.ALPHA
BEST = "\u2605"  # the best agent of a task
DASH = "\u2014"


@dataclass(frozen=True)
class Cell:
    text: str
    bold: bool = False
    best: bool = False
    note: str = ""
    """Shown after the cell's text and marks, never bold (a bold cell's adjusted p)."""


@dataclass
class Table:
    key: str
    title: str
    caption: str
    columns: list[str]
    rows: list[list[Cell]] = field(default_factory=list)
    records: list[dict[str, Any]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


# --- formatting -----------------------------------------------------------------------------------


def num(x: float, digits: int | None = None) -> str:
    if x is None or not math.isfinite(x):
        return DASH
    if digits is None:
        digits = 1 if abs(x) >= 100 else 2 if abs(x) >= 1 else 3
    return f"{x:.{digits}f}"


def mean_sem_text(ms: stats.MeanSem, full_n: int) -> str:
    """``mean ± sem``, with ``(n=k)`` when fewer seeds than the table's most (a ragged cell shows its n)."""
    if ms.n == 0:
        return DASH
    digits = 1 if abs(ms.mean) >= 100 else 2 if abs(ms.mean) >= 1 else 3
    text = num(ms.mean, digits) + (f" \u00b1 {num(ms.sem, digits)}" if math.isfinite(ms.sem) else "")
    return text + (f" (n={ms.n})" if ms.n < full_n else "")


#: What table 3 prints instead of an interval whose measured coverage at the cell's seeds is too low.
TOO_FEW_SEEDS = "too few seeds for a 95% interval"


def interval_text(e: stats.Estimate) -> str:
    """The point at three decimals, the bounds at two: at `stats.BOOTSTRAP_RESAMPLES` a bootstrap bound's
    Monte-Carlo error is below half of the second decimal, not of the third."""
    if not math.isfinite(e.value):
        return DASH
    if not e.supported:
        return f"{num(e.value, 3)} ({TOO_FEW_SEEDS})"
    ci = f" [{num(e.low, 2)}, {num(e.high, 2)}]" if math.isfinite(e.low) else " (no interval: n=1)"
    return num(e.value, 3) + ci


def interval_kind(statistic: str, e: stats.Estimate) -> str | None:
    """A record's word on its interval: the method, ``too few seeds``, or None where there is none."""
    if not e.supported:
        return "too few seeds"
    return stats.DEFAULT_INTERVALS[statistic] if math.isfinite(e.low) else None


#: How a caption names each of `stats.INTERVAL_METHODS`.
METHOD_CAPTIONS = {
    "percentile": "stratified-bootstrap percentile",
    "basic": "stratified-bootstrap basic (reverse percentile)",
    "bca": "stratified-bootstrap BCa",
    "t": "t",
}


def _r(x: float) -> float | None:
    """A record value: a float, or None for NaN (JSON has no NaN)."""
    return float(x) if x is not None and math.isfinite(x) else None


def _norm_caption(board: Board) -> str:
    if board.normalize == "paper":
        return (
            "Normalized per task by min-max over all agents' and seeds' final scores in this table (the "
            "paper's; it moves when an agent is added)."
        )
    return "Normalized per task by its fixed reference normalizer (0 = low, 1 = high; see the task's source)."


def _final_which(board: Board) -> str:
    return "the last evaluation" if board.last_k == 1 else f"the mean of the last {board.last_k} evaluations"


def _final_caption(board: Board) -> str:
    return f"Final performance: {_final_which(board)} of each seed (success rate on success-metric tasks)."


def _paper_code_notes(board: Board) -> list[str]:
    """A note naming the rows marked ``(paper code)`` (`viac_bench.report.data.label`), if any."""

    marked = [a for a in board.agents if PAPER_CODE_NOTE in a]
    if not marked:
        return []
    # the spec alone: a label's notes follow a space (as `split_spec` reads them), its /her the spec
    specs = sorted({a.partition(" ")[0].partition(VARIANT_SEP)[0] for a in marked})
    names = ", ".join(f"{spec} = {paper_code_alias(spec)}" for spec in specs)
    return [
        f"{PAPER_CODE_NOTE.strip()}: the variant the paper's public code runs where it differs from the "
        f"paper's definition ({names}; docs/fidelity.md)."
    ]


def _centralized_notes(board: Board) -> list[str]:
    """A note naming the rows marked ``(centralized)`` (`viac_bench.report.data.label`), if any."""

    if not any(CENTRALIZED_NOTE in a for a in board.agents):
        return []
    return [
        f"{CENTRALIZED_NOTE.strip()}: a single-agent algorithm as one controller of the whole team "
        "(observations and actions concatenated), the baseline beside the team learners."
    ]


def _aggregate_flag(board: Board, agent: str, rows_left_out: int = 0) -> str:
    parts = []
    missing = board.missing_tasks(agent)
    if missing:
        parts.append(f"missing {len(missing)} task(s): {', '.join(missing)}")
    if rows_left_out:
        parts.append(f"{rows_left_out} seed(s) without every task left out")
    return "; ".join(parts)


# --- 1: normalized score --------------------------------------------------------------------------


def normalized_score(board: Board) -> Table:
    full = board.max_seeds()
    t = Table(
        "normalized",
        "1. Normalized final performance",
        f"{_final_caption(board)} {_norm_caption(board)} Per seed, the mean over the agent's tasks; then "
        "mean \u00b1 SEM over seeds. Only seeds with every task count; the flag column says what is missing.",
        ["agent", "normalized score", "seeds", "tasks", "flag"],
    )
    results = []
    for a in board.agents:  # ranked by this table's score (`Board.rank_agents`), as every table lists them
        ms, ntasks = board.headline(a)
        left_out = int(np.isfinite(board.normalized_finals(a)).any(axis=1).sum()) - ms.n
        results.append((a, ms, ntasks, _aggregate_flag(board, a, left_out)))
    t.notes += _paper_code_notes(board) + _centralized_notes(board)
    for a, ms, ntasks, flag in results:
        t.rows.append(
            [
                Cell(a),
                Cell(mean_sem_text(ms, full)),
                Cell(str(ms.n)),
                Cell(f"{ntasks}/{len(board.tasks)}"),
                Cell(flag),
            ]
        )
        t.records.append(
            {"agent": a, "mean": _r(ms.mean), "sem": _r(ms.sem), "n": ms.n, "tasks": ntasks, "flag": flag}
        )
    return t


# --- 2: final performance per task ----------------------------------------------------------------


def p_text(p: float) -> str:
    """A p-value as a reader needs it: three decimals, or ``< 0.001``."""
    return DASH if not math.isfinite(p) else "< 0.001" if p < 0.001 else f"{p:.3f}"


#: The caption's name of each correction (`stats.CORRECTIONS`) and of the p it bolds by.
CORRECTION_CAPTIONS = {
    "holm": "Holm-adjusted (Holm-Bonferroni, family-wise error rate)",
    "bh": "Benjamini-Hochberg-adjusted (false-discovery rate)",
    "none": "uncorrected for multiple comparisons",
}


def final_performance(board: Board) -> Table:
    full = board.max_seeds()
    finals = {a: board.finals(a) for a in board.agents}
    # The family: every (agent vs its baseline) x task test the table makes; a test that cannot be made
    # (a side with fewer than two seeds) has a NaN p and is no member of it.
    cells_of = [(j, a) for j in range(len(board.tasks)) for a in board.agents]
    tests = {
        (j, a): stats.welch_test(finals[a][:, j], finals[base][:, j])
        if (base := board.baselines[a])
        else stats.Welch(math.nan, math.nan)
        for j, a in cells_of
    }
    raw = np.array([tests[c].p for c in cells_of])
    adjusted = dict(zip(cells_of, stats.adjust_pvalues(raw, board.correction), strict=True))
    family = int(np.isfinite(raw).sum())
    how = CORRECTION_CAPTIONS[board.correction]
    over = (
        f" over the {family} test{'s' if family != 1 else ''} of this table"
        if board.correction != "none"
        else ""
    )
    t = Table(
        "final",
        "2. Final performance per task",
        f"{_final_caption(board)} Mean \u00b1 SEM over seeds; {BEST} marks the best mean of each task; bold: "
        f"differs from the agent's baseline by Welch's t-test (scipy.stats.ttest_ind, equal_var=False), "
        f"{how} p < {board.alpha}{over} (every agent with a baseline x every task; p_adj beside a bold "
        "cell, raw and adjusted p in the CSV and JSON). (n=k): a cell with fewer seeds than the others.",
        ["agent", *board.tasks],
    )
    cells: dict[str, list[Cell]] = {a: [Cell(a)] for a in board.agents}
    for j, task in enumerate(board.tasks):
        means = {a: stats.mean_sem(finals[a][:, j]) for a in board.agents}
        best = max((ms.mean for ms in means.values() if ms.n), default=math.nan)
        for a in board.agents:
            ms, base, test, p_adj = means[a], board.baselines[a], tests[j, a], float(adjusted[j, a])
            sig = bool(math.isfinite(p_adj) and p_adj < board.alpha)
            is_best = bool(ms.n and ms.mean == best)
            note = f"(p_adj {p_text(p_adj)})" if sig else ""
            cells[a].append(Cell(mean_sem_text(ms, full), bold=sig, best=is_best, note=note))
            t.records.append(
                {
                    "task": task,
                    "agent": a,
                    "metric": board.info[task].metric,
                    "mean": _r(ms.mean),
                    "sem": _r(ms.sem),
                    "n": ms.n,
                    "best": is_best,
                    "baseline": base,
                    "p_value": _r(test.p),
                    "p_adjusted": _r(p_adj),
                    "correction": board.correction,
                    "alpha": board.alpha,
                    "significant": sig,
                }
            )
    t.rows = [cells[a] for a in board.agents]
    no_base = [a for a, b in board.baselines.items() if b is None and split_spec(a)[1]]
    if no_base:
        t.notes.append(f"No baseline in the store for: {', '.join(no_base)} (no test).")
    t.notes += _paper_code_notes(board) + _centralized_notes(board)
    return t


# --- 3: robust aggregates -------------------------------------------------------------------------


def _interval_caption() -> str:
    names = {"iqm": "IQM", "median": "median", "mean": "mean", "optimality_gap": "optimality gap"}
    names["poi"] = "P(improvement)"
    methods = "; ".join(f"{names[k]}: {METHOD_CAPTIONS[m]}" for k, m in stats.DEFAULT_INTERVALS.items())
    return (
        f"95% intervals ({methods}; {stats.BOOTSTRAP_RESAMPLES:,} bootstrap resamples, one sample per task), "
        "each method the one whose coverage, measured on simulated score matrices "
        f"(benchmarks/results/coverage.md), is closest to 95% at 3 and 5 seeds; where it is below "
        f"{stats.MIN_COVERAGE:.0%} at a row's seeds (the fewest of any task) and tasks, the cell says "
        f'"{TOO_FEW_SEEDS}" instead of printing a narrower interval.'
    )


def robust_aggregates(board: Board) -> Table:
    t = Table(
        "aggregates",
        "3. Robust aggregates of normalized scores",
        f"{_norm_caption(board)} IQM, median, mean and optimality gap (gamma = 1, lower is better), as "
        "defined by rliable (Agarwal et al. 2021). P(improvement): the probability that a run of the agent "
        "beats a run of its baseline on a task (Mann-Whitney U / nm), averaged over shared tasks. "
        + _interval_caption(),
        ["agent", "IQM", "median", "mean", "optimality gap", "baseline", "P(improvement)", "flag"],
    )
    for a in board.agents:
        m = board.normalized_finals(a)
        est = stats.aggregate_intervals(m)
        base = board.baselines[a]
        poi = (
            stats.probability_of_improvement(m, board.normalized_finals(base))
            if base
            else stats.Estimate(math.nan, math.nan, math.nan)
        )
        flag = _aggregate_flag(board, a)
        t.rows.append(
            [
                Cell(a),
                *(Cell(interval_text(est[k])) for k in stats.AGGREGATES),
                Cell(base or DASH),
                Cell(interval_text(poi)),
                Cell(flag),
            ]
        )
        rec: dict[str, Any] = {"agent": a}
        for k in stats.AGGREGATES:
            rec |= {k: _r(est[k].value), f"{k}_low": _r(est[k].low), f"{k}_high": _r(est[k].high)}
            rec[f"{k}_interval"] = interval_kind(k, est[k])
        rec |= {
            "baseline": base,
            "p_improvement": _r(poi.value),
            "p_improvement_low": _r(poi.low),
            "p_improvement_high": _r(poi.high),
            "p_improvement_interval": interval_kind("poi", poi),
            "flag": flag,
        }
        t.records.append(rec)
    return t


# --- 4: success -----------------------------------------------------------------------------------


def _success_auc(run: Run) -> float:
    c = run.curve
    ok = np.isfinite(c.success)
    return stats.area_under_curve(c.steps[ok], c.success[ok]) if ok.any() else math.nan


#: Success levels whose first-reach time table 4 reports.
REACH_LEVELS = (0.5, 0.9)


def _success_tasks(board: Board) -> list[str]:
    return [
        task
        for task in board.tasks
        if board.info[task].has_success
        or any(np.isfinite(r.curve.success).any() for r in board.runs if r.task == task)
    ]


def _first_reach(level: float) -> Callable[[Run], float]:
    return lambda r: stats.first_reach(r.curve.steps, r.curve.success, level)


def reach_text(reach: stats.Reach) -> str:
    """``mean ± SEM`` env steps of the seeds that reached the level, and how many did not (never averaged
    in): ``4000 ± 500; not reached in 2/5``, or ``not reached (0/5)``."""
    if reach.runs == 0:
        return DASH
    if reach.reached == 0:
        return f"not reached (0/{reach.runs})"
    text = f"{reach.mean:,.0f}" + (f" \u00b1 {reach.sem:,.0f}" if math.isfinite(reach.sem) else "")
    return text + (f"; not reached in {reach.not_reached}/{reach.runs}" if reach.not_reached else "")


def success(board: Board) -> Table:
    full = board.max_seeds()
    levels = [f"{level:.0%}" for level in REACH_LEVELS]
    final_success = (
        "the success rate of the last evaluation of each seed"
        if board.last_k == 1
        else f"each seed's success rate averaged over its last {board.last_k} evaluations"
    )
    t = Table(
        "success",
        "4. Success rate",
        f"Tasks that define success. Final: {final_success}. Area: "
        "the trapezoidal area under the success-rate curve over the evaluated steps, divided by their "
        "span (in [0, 1]). Mean \u00b1 SEM over seeds. Steps to X%: the env steps of each seed's first "
        "evaluation with a success rate of at least X%, mean \u00b1 SEM over the seeds that reached it; "
        "seeds that never did are counted (not reached in k/n), never averaged in.",
        [
            "task",
            "agent",
            "final success rate",
            "area under success curve",
            *(f"steps to {x}" for x in levels),
        ],
    )
    tasks = _success_tasks(board)
    for task in tasks:
        j = board.tasks.index(task)
        for a in board.agents:
            fin = stats.mean_sem(board.matrix(a, lambda r: board.final(r, lambda c: c.success))[:, j])
            auc = stats.mean_sem(board.matrix(a, _success_auc)[:, j])
            if fin.n == 0 and auc.n == 0:
                continue
            has_run = np.isfinite(board.matrix(a, lambda r: 0.0)[:, j])
            reach = [
                stats.reach_summary(board.matrix(a, _first_reach(level))[has_run, j])
                for level in REACH_LEVELS
            ]
            t.rows.append(
                [
                    Cell(task),
                    Cell(a),
                    Cell(mean_sem_text(fin, full)),
                    Cell(mean_sem_text(auc, full)),
                    *(Cell(reach_text(x)) for x in reach),
                ]
            )
            record: dict[str, Any] = {
                "task": task,
                "agent": a,
                "final": _r(fin.mean),
                "final_sem": _r(fin.sem),
                "n": fin.n,
                "auc": _r(auc.mean),
                "auc_sem": _r(auc.sem),
            }
            for level, x in zip(REACH_LEVELS, reach, strict=True):
                key = f"steps_to_{round(level * 100)}"
                record |= {
                    key: _r(x.mean),
                    f"{key}_sem": _r(x.sem),
                    f"{key}_reached": x.reached,
                    f"{key}_runs": x.runs,
                }
            t.records.append(record)
    if not tasks:
        t.notes.append("No task in this selection defines success.")
    return t


#: At most this many evaluation steps per row in the Markdown/HTML form of table 4b (CSV/JSON: all).
CURVE_POINTS = 10


def success_curves(board: Board) -> Table:
    """Success rate at each evaluation step, mean ± SEM over seeds: every step in the records, up to
    `CURVE_POINTS` evenly spaced ones (always the last) in the displayed rows."""
    t = Table(
        "success_curve",
        "4b. Success rate per evaluation",
        "Tasks that define success: the success rate at each evaluation (env steps: mean over seeds, "
        "\u00b1 SEM when more than one). Shown: up to "
        f"{CURVE_POINTS} evenly spaced evaluations per row, always the last; the CSV and JSON exports hold "
        "every evaluation. The learning-curve plot draws the same curves.",
        ["task", "agent", "seeds", "success rate by env step"],
    )
    for task in _success_tasks(board):
        for a in board.agents:
            steps, rows = board.curves(a, task, "success")
            if not len(rows):
                continue
            points = []
            for step, column in zip(steps, rows.T, strict=True):
                ms = stats.mean_sem(column)
                if ms.n == 0:
                    continue
                points.append((step, ms))
                t.records.append(
                    {
                        "task": task,
                        "agent": a,
                        "step": int(step),
                        "mean": _r(ms.mean),
                        "sem": _r(ms.sem),
                        "n": ms.n,
                    }
                )
            if not points:
                continue
            shown = sorted(
                {round(i * (len(points) - 1) / max(CURVE_POINTS - 1, 1)) for i in range(CURVE_POINTS)}
            )
            text = "; ".join(
                f"{points[i][0]:,.0f}: {num(points[i][1].mean, 2)}"
                + (f" \u00b1 {num(points[i][1].sem, 2)}" if math.isfinite(points[i][1].sem) else "")
                for i in shown
            )
            t.rows.append([Cell(task), Cell(a), Cell(str(len(rows))), Cell(text)])
    if not t.records:
        t.notes.append("No task in this selection recorded a success rate.")
    return t


# --- 5: overestimation bias, and gain versus bias --------------------------------------------------


def _bias(board: Board) -> Callable[[Run], float]:
    return lambda r: board.final(r, lambda c: c.q_bias)


def bias(board: Board) -> Table:
    full = board.max_seeds()
    t = Table(
        "bias",
        "5. Overestimation bias at the final evaluations",
        "Q-estimate minus the Monte-Carlo discounted return at the final evaluation(s) (positive = "
        "overestimation), mean \u00b1 SEM over seeds.",
        ["agent", *board.tasks],
    )
    for a in board.agents:
        m = board.matrix(a, _bias(board))
        row = [Cell(a)]
        for j, task in enumerate(board.tasks):
            ms = stats.mean_sem(m[:, j])
            row.append(Cell(mean_sem_text(ms, full)))
            t.records.append({"task": task, "agent": a, "bias": _r(ms.mean), "sem": _r(ms.sem), "n": ms.n})
        t.rows.append(row)
    if not any(r["n"] for r in t.records):
        t.notes.append("No run in this selection recorded a Q-bias.")
    return t


def gain_vs_bias(board: Board) -> Table:
    t = Table(
        "gain_vs_bias",
        "5b. Gain versus bias",
        "Per task: gain = the agent's mean normalized final score minus its baseline's; \u0394 bias = its "
        f"mean final Q-bias minus the baseline's (signed: > 0 is more overestimation). {BEST}: the largest "
        "gain on the task among agents whose bias did not increase.",
        ["task", "agent", "baseline", "gain", "\u0394 bias", "bias increased"],
    )
    entries = []
    for a, base in board.baselines.items():
        if base is None:
            continue
        na, nb = board.normalized_finals(a), board.normalized_finals(base)
        ba, bb = board.matrix(a, _bias(board)), board.matrix(base, _bias(board))
        for j, task in enumerate(board.tasks):
            gain = stats.mean_sem(na[:, j]).mean - stats.mean_sem(nb[:, j]).mean
            dbias = stats.mean_sem(ba[:, j]).mean - stats.mean_sem(bb[:, j]).mean
            if math.isfinite(gain):
                entries.append((task, a, base, gain, dbias))
    for task in board.tasks:
        ok = [e for e in entries if e[0] == task and math.isfinite(e[4]) and e[4] <= 0]
        top = max((e[3] for e in ok), default=math.nan)
        for e in (e for e in entries if e[0] == task):
            increased = None if not math.isfinite(e[4]) else bool(e[4] > 0)
            best = bool(increased is False and e[3] == top)
            inc_text = DASH if increased is None else ("yes" if increased else "no")
            t.rows.append(
                [
                    Cell(task),
                    Cell(e[1]),
                    Cell(e[2]),
                    Cell(num(e[3], 3), best=best),
                    Cell(num(e[4])),
                    Cell(inc_text),
                ]
            )
            t.records.append(
                {
                    "task": task,
                    "agent": e[1],
                    "baseline": e[2],
                    "gain": _r(e[3]),
                    "bias_delta": _r(e[4]),
                    "bias_increased": increased,
                    "best_without_bias_increase": best,
                }
            )
    if not entries:
        t.notes.append("No agent has a baseline in the store.")
    return t


# --- 6: compute cost ------------------------------------------------------------------------------


def _per_1k(series: Callable[[Curve], Array]) -> Callable[[Run], float]:
    """Rate per 1000 env steps of a cumulative series, at the run's last evaluation."""

    def rate(run: Run) -> float:
        c = run.curve
        return float(series(c)[-1] / c.steps[-1] * 1000) if c.steps.size and c.steps[-1] > 0 else math.nan

    return rate


_COSTS: dict[str, Callable[[Run], float]] = {
    "updates": _per_1k(lambda c: c.updates),
    "wall_s": _per_1k(lambda c: c.wall_s),
}


def _seeds_per_process(runs: list[Run]) -> str:
    """The distinct numbers of seeds that shared a process with these runs (provenance `seeds_batched`),
    ascending, as text ("3", "1, 2"); "?" for runs stored before the runner recorded it."""
    found = {p.get("seeds_batched") for r in runs for p in r.provenances()}
    known = [str(n) for n in sorted(n for n in found if n is not None)]
    return ", ".join(known + (["?"] if None in found else []))


#: What a run's wall time depends on besides its agent: the CPU model of each attempt, and how many seeds
#: shared each attempt's process. None where an attempt did not record one of them.
Setting = tuple[frozenset[str], frozenset[int]]


def _setting(run: Run) -> Setting | None:
    provs = run.provenances()
    cpus, batched = {p.get("cpu") for p in provs}, {p.get("seeds_batched") for p in provs}
    if None in cpus or None in batched:
        return None
    return frozenset(str(c) for c in cpus), frozenset(int(n) for n in batched)  # type: ignore[arg-type]


def _why_not_comparable(ours: list[Run], theirs: list[Run]) -> str:
    """Why two agents' runs on a task share no setting (`_setting`), in a few words."""
    provs = [p for r in ours + theirs for p in r.provenances()]
    missing = [
        what
        for what, k in (("host", "cpu"), ("seeds per process", "seeds_batched"))
        if any(p.get(k) is None for p in provs)
    ]
    if missing:
        return " and ".join(missing) + " not recorded"
    a, b = ({s for r in runs if (s := _setting(r))} for runs in (ours, theirs))
    hosts = {h for s in a for h in s[0]} != {h for s in b for h in s[0]}
    batched = {n for s in a for n in s[1]} != {n for s in b for n in s[1]}
    if hosts and batched:
        return "hosts and seeds per process differ"
    if hosts or batched:
        return "hosts differ" if hosts else "seeds per process differ"
    return "no run of one host and seeds per process in common"


@dataclass(frozen=True)
class RelativeWall:
    """An agent's wall time over its baseline's, like with like: per task, the ratio of their mean wall
    seconds per 1k steps over runs of one setting (CPU model, seeds per process) that both have, averaged
    over the task's shared settings, then over the tasks that have one."""

    ratio: float
    tasks: int
    """Tasks with a like-with-like comparison."""
    of: int
    """Tasks where both have runs."""
    why: str
    """Why the other tasks have none ("" when every task has)."""

    def text(self) -> str:
        if self.of == 0:
            return DASH
        if self.tasks == 0:
            return f"not comparable: {self.why}"
        out = num(self.ratio, 2) + "\u00d7"
        return (
            out if self.tasks == self.of else f"{out} ({self.tasks} of {self.of} tasks; others: {self.why})"
        )


def relative_wall(board: Board, agent: str, base: str | None) -> RelativeWall:
    if base is None:
        return RelativeWall(math.nan, 0, 0, "")
    wall = _COSTS["wall_s"]
    ratios, shared_tasks, whys = [], 0, set()
    for task in board.tasks:
        ours = [r for r in board.runs if r.agent == agent and r.task == task]
        theirs = [r for r in board.runs if r.agent == base and r.task == task]
        if not ours or not theirs:
            continue
        shared_tasks += 1
        by_setting: dict[Setting | None, tuple[list[float], list[float]]] = {}
        for side, runs in ((0, ours), (1, theirs)):
            for r in runs:
                if math.isfinite(w := wall(r)):
                    by_setting.setdefault(_setting(r), ([], []))[side].append(w)
        per_setting = [
            float(np.mean(a) / np.mean(b))
            for s, (a, b) in by_setting.items()
            if s is not None and a and b and np.mean(b) > 0
        ]
        if per_setting:
            ratios.append(float(np.mean(per_setting)))
        else:
            whys.add(_why_not_comparable(ours, theirs))
    ratio = float(np.mean(ratios)) if ratios else math.nan
    return RelativeWall(ratio, len(ratios), shared_tasks, "; ".join(sorted(whys)))


def compute_cost(board: Board) -> Table:
    t = Table(
        "compute",
        "6. Compute cost",
        "Gradient updates and wall-clock seconds per 1000 env steps at each run's last evaluation, mean over "
        "the agent's runs (wall time depends on the host, see the hosts above, and on how many seeds shared "
        "the run's process: seeds / process, a run trained with others on a seed axis, `--vectorize-seeds`, "
        "reports its process's wall time, spent on all of them; ? for runs stored before it was recorded). "
        "Relative updates: per task, the agent's mean over its baseline's, averaged over shared tasks. "
        "Relative wall time compares like with like: per task, only runs of one CPU model and one number of "
        "seeds per process that both the agent and its baseline have; a task with none is left out (named "
        "in the cell), and an agent with no such task reads 'not comparable' with why.",
        [
            "agent",
            "updates / 1k steps",
            "wall s / 1k steps",
            "seeds / process",
            "baseline",
            "updates (rel.)",
            "wall (rel.)",
        ],
    )
    mats = {(a, k): board.matrix(a, f) for a in board.agents for k, f in _COSTS.items()}

    def relative_updates(a: str, base: str | None) -> float:
        if base is None:
            return math.nan
        pairs = [
            (stats.mean_sem(mats[a, "updates"][:, j]).mean, stats.mean_sem(mats[base, "updates"][:, j]).mean)
            for j in range(len(board.tasks))
        ]
        # a baseline with no updates (learning never started) has no ratio: left out, not a crash
        ratios = [x / y for x, y in pairs if y != 0 and math.isfinite(x / y)]
        return float(np.mean(ratios)) if ratios else math.nan

    for a in board.agents:
        base = board.baselines[a]
        vals = {k: stats.mean_sem(mats[a, k].ravel()).mean for k in _COSTS}
        updates_rel = relative_updates(a, base)
        wall_rel = relative_wall(board, a, base)
        batched = _seeds_per_process([r for r in board.runs if r.agent == a])
        t.rows.append(
            [
                Cell(a),
                Cell(num(vals["updates"], 1)),
                Cell(num(vals["wall_s"], 2)),
                Cell(batched),
                Cell(base or DASH),
                Cell(num(updates_rel, 2) + ("\u00d7" if math.isfinite(updates_rel) else "")),
                Cell(wall_rel.text()),
            ]
        )
        t.records.append(
            {
                "agent": a,
                "updates_per_1k": _r(vals["updates"]),
                "wall_s_per_1k": _r(vals["wall_s"]),
                "seeds_per_process": batched,
                "baseline": base,
                "updates_rel": _r(updates_rel),
                "wall_s_rel": _r(wall_rel.ratio),
                "wall_s_rel_tasks": wall_rel.tasks,
                "wall_s_rel_of_tasks": wall_rel.of,
                "wall_s_rel_not_comparable": wall_rel.why or None,
            }
        )
    return t


# --- 7: sweeps ------------------------------------------------------------------------------------


def sweep_groups(agents: list[str]) -> list[tuple[str, str, str, list[tuple[str, str]]]]:
    """Agents that differ only in one parameter of one operator: ``(algorithm, operator, parameter,
    [(value, agent), ...])`` for every such family with at least two values, values sorted numerically
    where they are numbers."""
    families: dict[tuple[str, str, str, tuple[Any, ...]], list[tuple[str, str]]] = {}
    for agent in agents:
        head, ops = split_spec(agent)
        if len(ops) != 1:
            continue
        op, params = agentspec.parse_part(ops[0], agent)
        for p, v in params.items():
            rest = tuple(sorted((k, x) for k, x in params.items() if k != p))
            families.setdefault((head, op, p, rest), []).append((v, agent))

    def key(v: str) -> tuple[int, float, str]:
        try:
            return (0, float(v), v)
        except ValueError:
            return (1, 0.0, v)

    return [
        (head, op, p, sorted(members, key=lambda m: key(m[0])))
        for (head, op, p, _), members in sorted(families.items())
        if len({v for v, _ in members}) >= 2
    ]


def sweeps(board: Board) -> Table:
    full = board.max_seeds()
    t = Table(
        "sweeps",
        "7. Sweeps",
        "One operator with several values of one parameter. Normalized final score as in table 1; bias: the "
        "mean over tasks of the final Q-bias (table 5). Only explicit values count (an operator's default is "
        "not assumed).",
        ["algorithm", "operator", "parameter", "value", "agent", "normalized score", "bias", "flag"],
    )
    for head, op, p, members in sweep_groups(board.agents):
        for value, a in members:
            m = board.normalized_finals(a)
            have = [j for j in range(len(board.tasks)) if np.isfinite(m[:, j]).any()]
            ms = stats.task_averaged(m[:, have])
            b = board.matrix(a, _bias(board))
            task_bias = [stats.mean_sem(b[:, j]).mean for j in range(len(board.tasks))]
            task_bias = [x for x in task_bias if math.isfinite(x)]
            mean_bias = float(np.mean(task_bias)) if task_bias else math.nan
            flag = _aggregate_flag(board, a)
            t.rows.append(
                [
                    Cell(head),
                    Cell(op),
                    Cell(p),
                    Cell(value),
                    Cell(a),
                    Cell(mean_sem_text(ms, full)),
                    Cell(num(mean_bias)),
                    Cell(flag),
                ]
            )
            t.records.append(
                {
                    "algorithm": head,
                    "operator": op,
                    "parameter": p,
                    "value": value,
                    "agent": a,
                    "mean": _r(ms.mean),
                    "sem": _r(ms.sem),
                    "n": ms.n,
                    "bias": _r(mean_bias),
                    "flag": flag,
                }
            )
    if not t.records:
        t.notes.append("No operator appears with several values of one parameter.")
    return t


BUILDERS: tuple[Callable[[Board], Table], ...] = (
    normalized_score,
    final_performance,
    robust_aggregates,
    success,
    success_curves,
    bias,
    gain_vs_bias,
    compute_cost,
    sweeps,
)


def build_tables(board: Board) -> list[Table]:
    return [build(board) for build in BUILDERS]
