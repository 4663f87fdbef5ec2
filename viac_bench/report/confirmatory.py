"""The confirmatory analysis: the comparisons a board's experiment file declared before its runs (its
`[analysis]` table, `viac_bench.run.experiment.Analysis`), reported first, while every other table of the
board is labelled exploratory (`viac-bench leaderboard --config FILE.toml`).

The table uses the declared settings whatever the leaderboard's flags say: the metric (each seed's mean of its
last `last_k` evaluations), the normalization, the aggregate, alpha and the correction. It counts completed
runs only (`Run.complete`), even under `--all-runs`: a declared final score is a finished run's.

A declared spec meets the board's rows by canonical spec (`viac_bench.core.agentspec.canonical`, so `vi-td3`
is `td3+expectile`). A row label's note (`` (paper code)``, `` (centralized)``) is for readers and left out;
its variant (``/her``, ``/her:final``) pairs an agent with the baseline of the same variant, so on a
goal-conditioned suite ``["td3+expectile", "td3"]`` compares `td3+expectile/her` with `td3/her`.

The family the p-values are adjusted over is every comparison x task. A test that cannot be made (a side with
fewer than two seeds on the task) is no member of it, as in table 2 (`stats.adjust_pvalues` leaves NaN out):
it can make no false rejection.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np

from viac_bench.contracts.errors import UsageError
from viac_bench.report.data import Array, Board, Normalize, Run, row_key, spec_key
from viac_bench.report.tables import (
    CORRECTION_CAPTIONS,
    DASH,
    Cell,
    Table,
    _final_which,
    _interval_caption,
    _r,
    interval_kind,
    interval_text,
    mean_sem_text,
    num,
    p_text,
)
from viac_bench.results import stats
from viac_bench.run.experiment import Analysis

KEY = "confirmatory"
TITLE = "Confirmatory analysis"
#: How the caption and the rows name each aggregate an analysis may declare.
AGGREGATE_NAMES = {"iqm": "IQM", "mean": "mean", "median": "median"}
COLUMNS = ["comparison", "task", "agent", "baseline", "difference", "p", "p_adj", "verdict"]


@dataclass(frozen=True)
class Side:
    """One side of a declared comparison: the spec as the file spells it and the board's runs it matched."""

    spec: str
    label: str
    """The matched rows' label(s), or the declared spec (with the variant) where it matched none."""
    runs: tuple[Run, ...]


@dataclass(frozen=True)
class Comparison:
    index: int
    """The declared pair's place in the file's `comparisons`, from 1."""
    agent: Side
    baseline: Side

    @property
    def name(self) -> str:
        return f"{self.agent.label} vs {self.baseline.label}"


def comparisons(board: Board, analysis: Analysis) -> list[Comparison]:
    """Each declared pair as the board's runs meet it: one `Comparison` per variant either side ran (a pair
    neither ran: one, both sides without runs)."""
    rows: dict[tuple[str, str], list[Run]] = {}
    for r in board.runs:
        rows.setdefault(row_key(r.agent), []).append(r)

    def side(spec: str, variant: str) -> Side:
        runs = rows.get((spec_key(spec), variant), [])
        labels = sorted({r.agent for r in runs})
        return Side(spec, ", ".join(labels) if labels else spec + variant, tuple(runs))

    out = []
    for index, (agent, baseline) in enumerate(analysis.comparisons, 1):
        keys = {spec_key(agent), spec_key(baseline)}
        variants = sorted({variant for spec, variant in rows if spec in keys}) or [""]
        out += [Comparison(index, side(agent, v), side(baseline, v)) for v in variants]
    return out


def declared_board(board: Board, analysis: Analysis) -> Board:
    """`board` as the analysis reads it: its completed runs only, with the declared last-k, normalization,
    alpha and correction (its normalizers are set by `confirmatory_table`, which knows the compared runs)."""
    return dataclasses.replace(
        board,
        runs=[r for r in board.runs if r.complete],
        last_k=analysis.last_k,
        normalize=cast(Normalize, analysis.normalize),
        alpha=analysis.alpha,
        correction=analysis.correction,
        maps=[],
    )


def _normalizers(board: Board, finals: Mapping[str, Array], source: str) -> list[stats.Affine]:
    """One map per task: the fixed reference normalizer, or (``paper``) min-max over the final scores of
    every agent the analysis compares, so an exploratory agent added to the board never moves the result."""
    if board.normalize == "paper":
        return stats.minmax_normalizers(finals)
    unknown = [t for t in board.tasks if board.info[t].reference is None]
    if unknown:
        raise UsageError(
            f'{source}: [analysis] normalize = "reference", but task(s) {", ".join(unknown)} are not '
            "registered here, so their reference normalizer is unknown: install their plugin"
        )
    return [board.info[t].reference for t in board.tasks]  # type: ignore[misc]


def _plural(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


def confirmatory_table(board: Board, analysis: Analysis, source: str, planned: Sequence[str] = ()) -> Table:
    """The declared comparisons of `analysis` (declared in the file `source`) on `board`'s runs and tasks:
    per comparison and task, both sides' mean ± SEM of the final metric, their difference, Welch's p and its
    adjustment over the family; per comparison, the declared aggregate of both sides with its interval.

    `planned` names the tasks the file's campaign planned (its `tasks`, or its suite's): those without a
    run on the board are named under the table, outside the family, beside the number of tests planned."""
    board = declared_board(board, analysis)
    comps = comparisons(board, analysis)
    sides = [s for c in comps for s in (c.agent, c.baseline)]
    finals = {s.label: board.runs_matrix(s.runs, board.final) for s in sides}
    maps = _normalizers(board, {s.label: finals[s.label] for s in sides if s.runs}, source)
    tasks = range(len(board.tasks))
    cells = [(i, j) for i, c in enumerate(comps) if c.agent.runs and c.baseline.runs for j in tasks]
    tests = {
        (i, j): stats.welch_test(finals[comps[i].agent.label][:, j], finals[comps[i].baseline.label][:, j])
        for i, j in cells
    }
    raw = np.array([tests[cell].p for cell in cells], dtype=float)
    adjusted = dict(zip(cells, stats.adjust_pvalues(raw, analysis.correction), strict=True))
    family = int(np.isfinite(raw).sum())
    full = max((m.shape[0] for m in finals.values()), default=0)
    aggregate = AGGREGATE_NAMES[analysis.aggregate]
    norm = (
        "normalized per task by min-max over the final scores of every agent the analysis compares"
        if board.normalize == "paper"
        else "normalized per task by its fixed reference normalizer"
    )
    t = Table(
        KEY,
        TITLE,
        f"Declared in {source} before the runs: these comparisons are the board's confirmatory analysis, "
        "and every other table is exploratory. Computed with the file's settings, whatever the command line "
        f"says: final performance = {_final_which(board)} of each seed (success rate on success-metric "
        "tasks), completed runs only. Per task: mean \u00b1 SEM over seeds of the agent and of its baseline, "
        "the difference (agent minus baseline) and Welch's t-test (scipy.stats.ttest_ind, equal_var=False); "
        f"p_adj: {CORRECTION_CAPTIONS[analysis.correction]} over the family of every comparison x task, "
        f"{_plural(len(comps), 'comparison')} x {_plural(len(board.tasks), 'task')}: "
        f"{_plural(family, 'test')} made (a test needs two seeds on each side); verdict: differs (bold) "
        f"where p_adj < {analysis.alpha}. Per comparison: the {aggregate} of final scores {norm}, over the "
        f"tasks both sides ran x their seeds. {_interval_caption()}",
        list(COLUMNS),
    )
    for i, c in enumerate(comps):
        ids = {
            "comparison": c.index,
            "agent": c.agent.label,
            "baseline": c.baseline.label,
            "agent_spec": c.agent.spec,
            "baseline_spec": c.baseline.spec,
        }
        if not (c.agent.runs and c.baseline.runs):
            missing = " and ".join(s.label for s in (c.agent, c.baseline) if not s.runs)
            note = f"not tested: no completed runs of {missing} in the store"
            runs_text = [Cell("no completed runs" if not s.runs else DASH) for s in (c.agent, c.baseline)]
            t.rows.append(
                [Cell(c.name), Cell(DASH), *runs_text, Cell(DASH), Cell(DASH), Cell(DASH), Cell(note)]
            )
            t.records.append({**ids, "row": "missing", "task": None, "note": note})
            continue
        fa, fb = finals[c.agent.label], finals[c.baseline.label]
        for j, task in enumerate(board.tasks):
            ma, mb = stats.mean_sem(fa[:, j]), stats.mean_sem(fb[:, j])
            p, p_adj = tests[i, j].p, float(adjusted[i, j])
            sig = bool(math.isfinite(p_adj) and p_adj < analysis.alpha)
            diff = ma.mean - mb.mean
            if sig:
                verdict = "differs"
            elif math.isfinite(p):
                verdict = "no significant difference"
            elif ma.n == 0 or mb.n == 0:
                verdict = "no test: no runs of " + " and ".join(
                    s.label for s, ms in ((c.agent, ma), (c.baseline, mb)) if ms.n == 0
                )
            else:
                verdict = "no test: fewer than two seeds"
            t.rows.append(
                [
                    Cell(c.name),
                    Cell(task),
                    Cell(mean_sem_text(ma, full)),
                    Cell(mean_sem_text(mb, full)),
                    Cell(num(diff)),
                    Cell(p_text(p)),
                    Cell(p_text(p_adj)),
                    Cell(verdict, bold=sig),
                ]
            )
            t.records.append(
                {
                    **ids,
                    "row": "task",
                    "task": task,
                    "metric": board.info[task].metric,
                    "agent_mean": _r(ma.mean),
                    "agent_sem": _r(ma.sem),
                    "agent_n": ma.n,
                    "baseline_mean": _r(mb.mean),
                    "baseline_sem": _r(mb.sem),
                    "baseline_n": mb.n,
                    "difference": _r(diff),
                    "p_value": _r(p),
                    "p_adjusted": _r(p_adj),
                    "correction": analysis.correction,
                    "alpha": analysis.alpha,
                    "significant": sig,
                    "verdict": verdict,
                }
            )
        na, nb = stats.normalize(fa, maps), stats.normalize(fb, maps)
        shared = [j for j in tasks if np.isfinite(na[:, j]).any() and np.isfinite(nb[:, j]).any()]
        est = {
            side: stats.aggregate_intervals(m[:, shared])[analysis.aggregate]
            for side, m in (("agent", na), ("baseline", nb))
        }
        diff = est["agent"].value - est["baseline"].value
        t.rows.append(
            [
                Cell(c.name),
                Cell(f"{aggregate} over {_plural(len(shared), 'task')}"),
                Cell(interval_text(est["agent"])),
                Cell(interval_text(est["baseline"])),
                Cell(num(diff, 3)),
                Cell(DASH),
                Cell(DASH),
                Cell(DASH),
            ]
        )
        record: dict[str, Any] = {**ids, "row": "aggregate", "task": None, "statistic": analysis.aggregate}
        for side, e in est.items():
            record |= {
                f"{side}_value": _r(e.value),
                f"{side}_low": _r(e.low),
                f"{side}_high": _r(e.high),
                f"{side}_interval": interval_kind(analysis.aggregate, e),
            }
        t.records.append(record | {"tasks": len(shared), "difference": _r(diff)})
    unrun = [task for task in planned if task not in board.tasks]
    if unrun:
        t.notes.append(
            f"Planned in {source} but without a run counted here, so outside the family: {', '.join(unrun)} "
            f"({len(unrun)} of the {_plural(len(planned), 'planned task')}); the family holds the "
            f"{_plural(family, 'test')} made, of the {len(analysis.comparisons) * len(planned)} the plan "
            "declared."
        )
    return t


def exploratory(tables: Sequence[Table], source: str) -> list[Table]:
    """Copies of `tables` whose captions say that their tests are exploratory."""
    note = (
        f" Exploratory: not among the comparisons {source} declared before the runs (those are the "
        "confirmatory analysis, the first table)."
    )
    return [dataclasses.replace(t, caption=t.caption + note) for t in tables]


def analysis_metadata(analysis: Analysis, source: str, family: int, planned: int = 0) -> dict[str, str]:
    """The provenance line naming the declared analysis (first in every export's metadata, and so in the
    Markdown header); `planned`: the tests the campaign's tasks would give (0: not known)."""
    pairs = "; ".join(f"{a} vs {b}" for a, b in analysis.comparisons)
    of_planned = f" (of {planned} planned)" if planned and planned != family else ""
    return {
        "analysis": (
            f"declared in {source} before the runs: {pairs}; metric {analysis.metric} (the mean of each "
            f"seed's last {analysis.last_k} evaluations), normalize {analysis.normalize}, aggregate "
            f"{analysis.aggregate}, alpha {analysis.alpha}, correction {analysis.correction} over "
            f"{_plural(family, 'test')}{of_planned}; confirmatory: the first table; every other table's "
            "tests are exploratory"
        )
    }


def with_analysis(
    board: Board,
    tables: Sequence[Table],
    meta: Mapping[str, Any],
    analysis: Analysis,
    source: str,
    planned: Sequence[str] = (),
) -> tuple[list[Table], dict[str, Any]]:
    """The leaderboard of `board` (its `tables` and `meta`, as the flags made them) with the analysis
    `source` declares: the confirmatory table first, every other table labelled exploratory, and the analysis
    named first in the metadata (`planned`: the campaign's tasks, see `confirmatory_table`)."""
    first = confirmatory_table(board, analysis, source, planned)
    family = sum(1 for r in first.records if r["row"] == "task" and r["p_value"] is not None)
    planned_tests = len(analysis.comparisons) * len(planned)
    return [first, *exploratory(tables, source)], {
        **analysis_metadata(analysis, source, family, planned_tests),
        **meta,
    }
