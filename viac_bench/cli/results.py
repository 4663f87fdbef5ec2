"""`viac-bench results` (one row per evaluation), `viac-bench status` (runs by status, progress) and
`viac-bench backup` (a consistent copy of a store). All three open the store read-only."""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from typing import Any

from viac_bench.cli.table import render_table
from viac_bench.learning.her import VARIANT_SEP, label_suffix
from viac_bench.results.csvsafe import write_rows
from viac_bench.results.files import status_now
from viac_bench.results.store import DEFAULT_STORE, RESULT_COLUMNS, STATUSES, Store, writer_active


def _cmd_results(args: argparse.Namespace) -> int:
    with Store(args.store, read_only=True) as store:
        rows = [{c: r[c] for c in RESULT_COLUMNS} for r in store.evaluations() if _wanted(r, args)]
    if args.format == "json":
        print(json.dumps(rows, indent=2))
    else:
        rows = [{**row, **{c: _json_cell(row[c]) for c in _JSON_COLUMNS}} for row in rows]
        write_rows(sys.stdout, RESULT_COLUMNS, rows)  # cells a spreadsheet would run as formulas neutralized
    return 0


#: Columns of `results` that hold a JSON value (an object or a list): JSON text in a CSV cell.
_JSON_COLUMNS = ("policy", "agent_returns")


def _json_cell(value: Any) -> str:
    return "" if value is None else json.dumps(value)


def _wanted(row: dict[str, Any], args: argparse.Namespace) -> bool:
    return (args.suite is None or row["suite"] == args.suite) and (
        args.task is None or row["task"] == args.task
    )


def _short_task(task_id: str) -> str:
    """`robotics/FetchReach-v1` -> `FetchReach`: the short name `run --tasks` takes."""
    name = task_id.split("/")[-1]
    head, _, version = name.rpartition("-v")
    return head if head and version.isdigit() else name


#: Above this many runs, `status` prints one row per (task, agent) and only the runs that need a look.
SHOW_RUNS_UP_TO = 40


def _cmd_status(args: argparse.Namespace) -> int:

    with Store(args.store, read_only=True) as store:
        runs = store.runs(suite=args.suite)
        coverage = store.coverage([r.key for r in runs])
    driver = writer_active(args.store)  # after the connection closed (see `writer_active`)
    rows: list[dict[str, Any]] = []
    for r in runs:
        cov = coverage[r.key]
        status = status_now(r, driver)
        error = (f"step {r.error_step}: " if r.error_step is not None else "") + (r.error or "")
        if status == "pending":  # never started; an older driver's "stopped before it finished" says nothing
            error = ""
        elif status != r.status:  # its driver was killed: the run resumes at the next run
            error = "its driver is gone (killed?); resumes at the next `viac-bench run`"
        if status == "completed" and not cov.complete:
            missing = ", ".join(map(str, cov.missing))
            lacking = cov.expected - cov.stored
            error = f"INCOMPLETE: misses {lacking} evaluation(s) (steps {missing}); a rerun redoes them"
        rows.append(
            {
                "key": r.key,
                "suite": r.suite,
                "task": r.task_id,
                # as the leaderboard's rows: the stored canonical spec, then /her
                "agent": r.agent + label_suffix(r.config.get("her")),
                "seed": r.seed,
                "status": status,
                "progress": f"{r.progress_step}/{r.steps}",
                "evals": f"{cov.stored}/{cov.expected}",
                "complete": cov.complete,
                "wall_s": round(r.wall_s, 1),
                "node": r.node or "",
                "error": error,
            }
        )
    shown = [
        row
        for row in rows
        if (not args.status or row["status"] in args.status)
        and (args.task is None or args.task in (row["task"], _short_task(row["task"])))
        and (args.agent is None or args.agent in (row["agent"], row["agent"].split(VARIANT_SEP)[0]))
    ]
    if (args.status or args.task or args.agent) and not shown:
        print(f"no run of the {len(rows)} in the store matches the filters", file=sys.stderr)
    rows, runs = shown, [r for r in runs if r.key in {row["key"] for row in shown}]
    counts = Counter(row["status"] for row in rows)
    incomplete = sum(1 for row in rows if row["status"] == "completed" and not row["complete"])
    if args.format == "json":
        doc = {"counts": {s: counts.get(s, 0) for s in STATUSES}, "incomplete": incomplete, "runs": rows}
        print(json.dumps(doc, indent=2))
        return 0
    total_steps = sum(r.steps for r in runs)
    done_steps = sum(min(r.progress_step, r.steps) for r in runs)
    summary = ", ".join(f"{counts.get(s, 0)} {s}" for s in STATUSES)
    pct = 100.0 * done_steps / total_steps if total_steps else 0.0
    flag = f"; {incomplete} completed run(s) INCOMPLETE (missing evaluations)" if incomplete else ""
    print(f"{len(runs)} runs: {summary}; {done_steps:,}/{total_steps:,} env steps ({pct:.1f}%){flag}")
    columns = ("key", "task", "agent", "seed", "status", "progress", "evals", "wall_s", "error")
    if args.runs or len(rows) <= SHOW_RUNS_UP_TO:
        if rows:
            print(render_table(rows, columns))
        return 0
    # Many runs: one row per (task, agent), then only the runs that need a look (failed, interrupted,
    # incomplete); --runs lists every run and --status/--task/--agent choose which.
    groups: dict[tuple[str, str], Counter[str]] = {}
    for row in rows:
        groups.setdefault((row["task"], row["agent"]), Counter())[row["status"]] += 1
    summary_rows = [
        {"task": t, "agent": a, "runs": sum(c.values()), **{st: c.get(st, 0) for st in STATUSES}}
        for (t, a), c in groups.items()
    ]
    print(render_table(summary_rows, ("task", "agent", "runs", *STATUSES)))
    attention = [r for r in rows if r["status"] in ("failed", "interrupted") or r["error"]]
    if attention:
        print(f"{len(attention)} run(s) to look at:")
        print(render_table(attention, columns))
    print(f"(--runs lists all {len(rows)} runs; --status, --task and --agent choose which)")
    return 0


def _cmd_backup(args: argparse.Namespace) -> int:
    with Store(args.store, read_only=True) as store:
        store.backup(args.dest)
    print(f"copied {args.store} (with its WAL) to {args.dest}")
    return 0


def configure(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "results",
        help="every stored evaluation, one row each (CSV or JSON)",
        description="Print one row per stored evaluation: " + ", ".join(RESULT_COLUMNS) + ".",
    )
    p.add_argument("--store", default=str(DEFAULT_STORE), help=f"results file (default {DEFAULT_STORE})")
    p.add_argument("--format", choices=("csv", "json"), default="csv")
    p.add_argument("--suite", help="only this suite")
    p.add_argument("--task", help="only this task id")
    p.set_defaults(func=_cmd_results)

    p = sub.add_parser(
        "status",
        help="runs in a store by status, with progress",
        description="Show the runs in a store: how many per status, and each run's progress and error.",
    )
    p.add_argument("--store", default=str(DEFAULT_STORE), help=f"results file (default {DEFAULT_STORE})")
    p.add_argument("--format", choices=("table", "json"), default="table")
    p.add_argument("--suite", help="only this suite")
    p.add_argument("--task", help="only this task (its id or short name)")
    p.add_argument("--agent", metavar="SPEC", help="only this agent, as the table labels it (td3+expectile)")
    p.add_argument(
        "--status",
        action="append",
        choices=STATUSES,
        help="only runs of this status (repeatable; a running run whose driver is gone counts as "
        "interrupted)",
    )
    p.add_argument(
        "--runs",
        action="store_true",
        help=f"list every run (default: up to {SHOW_RUNS_UP_TO}; more are summarized by task and agent)",
    )
    p.set_defaults(func=_cmd_status)

    p = sub.add_parser(
        "backup",
        help="copy a store safely (its WAL included), also while a run writes it",
        description="Copy the store, main file and WAL, into one new self-contained SQLite file through "
        "SQLite's backup API. A plain copy of results.db alone can miss what its results.db-wal holds.",
    )
    p.add_argument("dest", help="the new file (must not exist)")
    p.add_argument("--store", default=str(DEFAULT_STORE), help=f"results file (default {DEFAULT_STORE})")
    p.set_defaults(func=_cmd_backup)
