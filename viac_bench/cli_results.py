"""`viac-bench results` (one row per evaluation) and `viac-bench status` (runs by status, progress)."""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections import Counter
from typing import Any

from viac_bench.store import DEFAULT_STORE, RESULT_COLUMNS, STATUSES, Store


def _cmd_results(args: argparse.Namespace) -> int:
    with Store(args.store, create=False) as store:
        rows = [{c: r[c] for c in RESULT_COLUMNS} for r in store.evaluations() if _wanted(r, args)]
    if args.format == "json":
        print(json.dumps(rows, indent=2))
    else:
        writer = csv.DictWriter(sys.stdout, fieldnames=RESULT_COLUMNS, lineterminator="\n")
        writer.writeheader()
        for row in rows:  # the policy (a JSON object, or empty) as its JSON text
            writer.writerow({**row, "policy": "" if row["policy"] is None else json.dumps(row["policy"])})
    return 0


def _wanted(row: dict[str, Any], args: argparse.Namespace) -> bool:
    return (args.suite is None or row["suite"] == args.suite) and (
        args.task is None or row["task"] == args.task
    )


def _cmd_status(args: argparse.Namespace) -> int:
    from viac_bench.agentspec import relabel
    from viac_bench.cli import render_table
    from viac_bench.her import label_suffix

    with Store(args.store, create=False) as store:
        runs = store.runs(suite=args.suite)
    counts = Counter(r.status for r in runs)
    rows = [
        {
            "key": r.key,
            "suite": r.suite,
            "task": r.task_id,
            # as the leaderboard's rows: today's canonical spec (td3+bon:rank=bf16 for an old bon run), |her
            "agent": relabel(r.agent, r.config) + label_suffix(r.config.get("her")),
            "seed": r.seed,
            "status": r.status,
            "progress": f"{r.progress_step}/{r.steps}",
            "wall_s": round(r.wall_s, 1),
            "node": r.node or "",
            "error": (f"step {r.error_step}: " if r.error_step is not None else "") + (r.error or ""),
        }
        for r in runs
    ]
    if args.format == "json":
        print(json.dumps({"counts": {s: counts.get(s, 0) for s in STATUSES}, "runs": rows}, indent=2))
        return 0
    total_steps = sum(r.steps for r in runs)
    done_steps = sum(min(r.progress_step, r.steps) for r in runs)
    summary = ", ".join(f"{counts.get(s, 0)} {s}" for s in STATUSES)
    pct = 100.0 * done_steps / total_steps if total_steps else 0.0
    print(f"{len(runs)} runs: {summary}; {done_steps:,}/{total_steps:,} env steps ({pct:.1f}%)")
    if runs:
        print(render_table(rows, ("key", "task", "agent", "seed", "status", "progress", "wall_s", "error")))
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
    p.set_defaults(func=_cmd_status)
