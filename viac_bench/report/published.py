"""Scores that papers publish, beside the board's own at the same number of env steps.

A published file is a CSV, one row per (task, method) a paper reports, with the columns of `COLUMNS`:
``task`` (a task of the suite, by name or id: ``cartpole-swingup`` or ``dmc/cartpole-swingup-v1``),
``method`` (the paper's name for it), ``compare`` (the agent of this board it stands beside: ``sac``),
``steps`` (the env steps it is reported at), ``mean`` and ``std`` (across seeds), ``seeds`` (empty where the
paper does not say), ``source`` (paper, table, and row) and ``protocol`` (what its steps count and what else
differs). ``docs/published/`` holds the ones this project cites.

No test is made: a row is summary statistics of another protocol, so the table shows the difference and
whether our mean lies inside the published spread (mean +- one standard deviation), and it is exploratory
wherever it appears.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from viac_bench.contracts.errors import UsageError, ViacError
from viac_bench.core import registry
from viac_bench.report.data import Array, Board, Run, row_key
from viac_bench.report.tables import DASH, Cell, Table, num

#: The columns of a published file, in the order the docs list them; ``seeds`` may be empty.
COLUMNS = ("task", "method", "compare", "steps", "mean", "std", "seeds", "source", "protocol")


@dataclass(frozen=True)
class Published:
    """One published score: `method` on `task` after `steps` env steps, `mean` +- `std` over `seeds`."""

    task: str
    method: str
    compare: str
    steps: int
    mean: float
    std: float
    seeds: int | None
    source: str
    protocol: str


def read_published(path: str | Path) -> list[Published]:
    """The rows of a published file; a missing file, a missing column or a bad value is one `UsageError`
    naming the file, the line and the value."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")  # a spreadsheet's export may open with a BOM
    except OSError as exc:
        raise UsageError(f"--published {str(path)!r}: cannot read it ({exc.strerror or exc})") from exc
    reader = csv.DictReader(text.splitlines())
    missing = [c for c in COLUMNS if c not in (reader.fieldnames or [])]
    if missing:
        raise UsageError(
            f"--published {str(path)!r}: no column {', '.join(missing)}; a published file has the columns "
            f"{', '.join(COLUMNS)}"
        )
    rows = []
    for line, raw in enumerate(reader, start=2):
        where = f"--published {str(path)!r} line {line}"
        texts = {c: (raw[c] or "").strip() for c in ("task", "method", "compare", "source", "protocol")}
        for column, value in texts.items():
            if not value:
                raise UsageError(f"{where}: {column} is empty; every row names its {column}")
        seeds = int(_number(raw, where, "seeds", whole=True, low=1)) if (raw["seeds"] or "").strip() else None
        rows.append(
            Published(
                task=texts["task"],
                method=texts["method"],
                compare=texts["compare"],
                steps=int(_number(raw, where, "steps", whole=True, low=1)),
                mean=_number(raw, where, "mean", low=-math.inf),
                std=_number(raw, where, "std"),
                seeds=seeds,
                source=texts["source"],
                protocol=texts["protocol"],
            )
        )
    return rows


def _number(
    raw: dict[str, str | None], where: str, column: str, whole: bool = False, low: float = 0.0
) -> float:
    """The number in `column` of one row, at least `low` (a whole number where `whole`), else a one-line
    `UsageError` naming `where` and the value."""
    value = (raw.get(column) or "").strip()
    try:
        x = int(value) if whole else float(value)
    except ValueError:
        x = math.nan
    if not (math.isfinite(x) and x >= low):
        kind = "a whole number" if whole else "a number"
        bound = "" if low == -math.inf else f" of at least {low:g}"
        raise UsageError(f"{where}: {column} {value!r} is not {kind}{bound}")
    return x


def _task_id(name: str, board: Board) -> tuple[str | None, str]:
    """The board's id of the task a published row names (by id, or by name within the board's suite), or
    None and why it is not on the board."""
    if name in board.tasks:
        return name, ""
    try:
        spec = registry.get_task(name, board.suite)
    except ViacError:
        return None, f"not a task of suite {board.suite}"
    return (spec.id, "") if spec.id in board.tasks else (None, "no run of the task counted on this board")


def score_at(board: Board, run: Run, steps: int) -> float:
    """`run`'s score (the task's metric) at its evaluation at `steps`, as a paper reports a score at a
    number of steps; NaN where the run has no evaluation there."""
    at = run.curve.score(board.info[run.task].metric)[run.curve.steps == steps]
    return float(at[0]) if at.size else math.nan


def _std(x: Array) -> float:
    x = x[np.isfinite(x)]
    return float(np.std(x, ddof=1)) if x.size > 1 else math.nan


def published_table(board: Board, rows: list[Published], source: str) -> Table:
    """The table of the published rows that match the board (their task on it, their `compare` agent among
    its rows, an evaluation of ours at their steps), each beside that agent's score there."""
    t = Table(
        "published",
        "8. Published scores beside ours",
        f"Scores published elsewhere ({source}), each beside the agent of this board its row names, at the "
        "same env steps: ours is each seed's evaluation at those steps, the score a paper reports at a "
        "number of steps (not table 2's final performance where that averages several evaluations). Both "
        "sides: mean \u00b1 standard deviation over seeds (not SEM: the spread papers publish). Inside: our "
        "mean lies within the published mean \u00b1 one standard deviation. Their protocols differ from ours "
        "as the notes say, so no test is made.",
        ["task", "env steps", "published", "ours", "ours \u2212 published", "inside"],
    )
    # why a row is not shown -> (method, steps) -> its tasks, so the note names each group once
    left_out: dict[str, dict[tuple[str, int], list[str]]] = {}
    cited: dict[str, str] = {}
    # the board's row of `compare` as an experiment file's spec meets it: by canonical spec and variant
    keys = {a: row_key(a) for a in board.agents}
    for p in rows:
        task, why = _task_id(p.task, board)
        ours = np.array([], dtype=float)
        want = row_key(p.compare)
        agents = [a for a, key in keys.items() if key == want]
        if task is not None and not agents:
            why = f"no {p.compare} on this board"
        elif task is not None:
            runs = [r for r in board.runs if r.agent in agents and r.task == task]
            ours = np.array([score_at(board, r, p.steps) for r in runs], dtype=float)
            why = "" if np.isfinite(ours).any() else f"no evaluation of {p.compare} at those steps"
        if why or task is None:
            left_out.setdefault(why, {}).setdefault((p.method, p.steps), []).append(p.task)
            continue
        mean, std, n = float(np.nanmean(ours)), _std(ours), int(np.isfinite(ours).sum())
        diff = mean - p.mean
        inside = abs(diff) <= p.std
        in_std = f" ({diff / p.std:+.2f} std)" if p.std > 0 else ""
        seeds = DASH if p.seeds is None else str(p.seeds)
        digits = 1 if abs(p.mean) >= 100 else None  # both sides' spread in their mean's digits
        t.rows.append(
            [
                Cell(task),
                Cell(str(p.steps)),
                Cell(f"{p.method}: {num(p.mean, digits)} \u00b1 {num(p.std, digits)} (n={seeds})"),
                Cell(f"{', '.join(agents)}: {num(mean, digits)} \u00b1 {num(std, digits)} (n={n})"),
                Cell(f"{diff:+.1f}{in_std}"),
                Cell("yes" if inside else "no"),
            ]
        )
        t.records.append(
            {
                "task": task,
                "method": p.method,
                "source": p.source,
                "published_steps": p.steps,
                "published_mean": p.mean,
                "published_std": p.std,
                "published_seeds": p.seeds,
                "agent": ", ".join(agents),
                "mean": mean,
                "std": None if math.isnan(std) else std,
                "n": n,
                "difference": diff,
                "inside": inside,
            }
        )
        cited.setdefault(p.source, p.protocol)
    t.notes += [f"{src}: {protocol}" for src, protocol in cited.items()]
    for why, groups in left_out.items():
        which = "; ".join(
            f"{m} at {steps} steps on {', '.join(tasks)}" for (m, steps), tasks in groups.items()
        )
        t.notes.append(f"Not shown ({why}): {which}.")
    if not t.records:
        t.notes.append("No published row matches this board's tasks, agents and evaluation steps.")
    return t
