"""The store's schema: its tables, its version, and the check that refuses any file of another version.

`SCHEMA` creates the tables of version `SCHEMA_VERSION` (4) in an empty file; the file's `user_version`
says which schema it holds. Stores of versions 1 to 3 (from before per-attempt provenance) are refused in
one line naming their version, untouched: every store this repository holds is at version 4, and
viac-bench up to commit 2189505, which still has the migrations, reads such a store and migrates it in
place when it writes it. A later change of the schema bumps `SCHEMA_VERSION` and adds the migration from
the version before, applied by a writer in one transaction.

Version 4's tables, in the column order the released migrations left them in (so a store created here and
one migrated there read alike, `SELECT *` included):

- `runs`: one row per run key (task x agent x seed x budget): status, error, timings, the full resolved
  config and the provenance (package versions, git commit, host, CPU/GPU, torch threads) as JSON.
- `evaluations`: one row per (run, env step): per-episode returns, lengths and successes as JSON lists,
  their mean/std, the success rate where the task has success, the overestimation bias; `policy`, the
  policy that ran where it was not the agent's current one (TD7's checkpoint, JSON); `agent_returns`, on
  multi-agent tasks each agent's return per episode in the task's agent order (JSON, NULL for single-agent
  tasks). `(run_key, step)` is the primary key, so an evaluation can be replaced but never duplicated.
- `train_metrics`: training metrics at a coarser interval, one JSON object per (run, step).
- `attempts`: one row per (run, attempt): when it started, from which env step, its provenance (as
  `runs.provenance` holds the last attempt's) and, where the checkout had local changes, their diff. Rows
  with no start time or step, their provenance marked `"recorded": "migrated"`, are the last attempts of
  runs stored before version 4, as its migration recorded them.
"""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path
from typing import Any

from viac_bench.contracts.errors import UsageError
from viac_bench.results.files import file_uri

#: Status values of a run. `interrupted` (Ctrl-C, a lost worker) and `failed` runs are resumable.
STATUSES = ("pending", "running", "completed", "failed", "interrupted")

SCHEMA_VERSION = 4

#: The tables of `SCHEMA_VERSION`, created in an empty store.
SCHEMA = """
CREATE TABLE runs (
    key           TEXT PRIMARY KEY,
    suite         TEXT NOT NULL,
    task_id       TEXT NOT NULL,
    task_version  INTEGER NOT NULL,
    agent         TEXT NOT NULL,
    config        TEXT NOT NULL,
    seed          INTEGER NOT NULL,
    budget        TEXT NOT NULL,
    steps         INTEGER NOT NULL,
    status        TEXT NOT NULL
                  CHECK (status IN ('pending', 'running', 'completed', 'failed', 'interrupted')),
    error         TEXT,
    error_step    INTEGER,
    progress_step INTEGER NOT NULL DEFAULT 0,
    attempts      INTEGER NOT NULL DEFAULT 0,
    created_at    REAL NOT NULL,
    started_at    REAL,
    finished_at   REAL,
    wall_s        REAL NOT NULL DEFAULT 0,
    node          TEXT,
    provenance    TEXT NOT NULL DEFAULT '{}'
);
CREATE INDEX runs_by_task_agent ON runs (suite, task_id, agent);
CREATE TABLE evaluations (
    run_key       TEXT NOT NULL REFERENCES runs (key) ON DELETE CASCADE,
    step          INTEGER NOT NULL,
    updates       INTEGER NOT NULL,
    wall_s        REAL NOT NULL,
    returns       TEXT NOT NULL,
    lengths       TEXT NOT NULL,
    successes     TEXT,
    return_mean   REAL NOT NULL,
    return_std    REAL NOT NULL,
    success_rate  REAL,
    q_bias        REAL,
    policy        TEXT,
    agent_returns TEXT,
    PRIMARY KEY (run_key, step)
) WITHOUT ROWID;
CREATE TABLE train_metrics (
    run_key TEXT NOT NULL REFERENCES runs (key) ON DELETE CASCADE,
    step    INTEGER NOT NULL,
    metrics TEXT NOT NULL,
    PRIMARY KEY (run_key, step)
) WITHOUT ROWID;
CREATE TABLE attempts (
    run_key    TEXT NOT NULL REFERENCES runs (key) ON DELETE CASCADE,
    attempt    INTEGER NOT NULL,
    started_at REAL,
    from_step  INTEGER,
    provenance TEXT NOT NULL,
    dirty_diff TEXT,
    PRIMARY KEY (run_key, attempt)
) WITHOUT ROWID;
"""

#: The tables of a store, each read by `contents_without_timings`.
TABLES = ("runs", "evaluations", "train_metrics", "attempts")


def check_version(db: sqlite3.Connection, where: str, *, read_only: bool) -> int:
    """The schema version of the open file `db` (the store `where`): `SCHEMA_VERSION`, or 0 for an empty
    file a writer fills. Anything else is refused in one `UsageError` line before anything is written: a
    newer or an older viac-bench store, another program's database, a negative version, and (for a reader)
    an empty file."""
    version = int(db.execute("PRAGMA user_version").fetchone()[0])
    tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    shown = repr(where)
    if version > SCHEMA_VERSION:
        raise UsageError(
            f"store {shown} has schema version {version}, newer than this viac-bench reads "
            f"({SCHEMA_VERSION}); upgrade viac-bench (nothing was changed)"
        )
    if version < 0 or (version > 0 and "runs" not in tables):
        raise UsageError(
            f"{shown} is not a viac-bench store (schema version {version}, tables: "
            f"{', '.join(sorted(tables)) or 'none'}); refusing to touch it"
        )
    if 0 < version < SCHEMA_VERSION:
        raise UsageError(
            f"store {shown} has schema version {version}, older than the {SCHEMA_VERSION} this viac-bench "
            f"reads (nothing was changed); viac-bench at commit 2189505 reads it, and migrates it to "
            f"{SCHEMA_VERSION} in place when it writes it"
        )
    if version == 0 and tables:
        raise UsageError(
            f"{shown} is a SQLite database of another program (tables: {', '.join(sorted(tables)[:5])}), "
            "not a viac-bench store; refusing to touch it"
        )
    if version == 0 and read_only:
        raise UsageError(f"{shown} is an empty file, not a viac-bench store yet; `viac-bench run` fills it")
    return version


def create(db: sqlite3.Connection) -> None:
    """Create the tables of `SCHEMA_VERSION` in the empty store `db`, inside the caller's transaction."""
    for statement in (s.strip() for s in SCHEMA.split(";")):
        if statement:
            db.execute(statement)
    db.execute(f"PRAGMA user_version={SCHEMA_VERSION}")


#: What records when or where a run ran rather than what it computed: two stores of the same runs (on two
#: executors, say) differ only in these. Columns of any table, and keys of a train_metrics JSON object.
TIMING_COLUMNS = frozenset({"created_at", "started_at", "finished_at", "wall_s", "node"})
TIMING_METRICS = frozenset({"steps_per_s"})


def contents_without_timings(path: str | Path) -> dict[str, list[dict[str, Any]]]:
    """Every row of every table of the store at `path` (read only, as stored: a table it lacks is absent),
    JSON decoded, sorted, without `TIMING_COLUMNS` and `TIMING_METRICS`: equal for two stores that hold the
    same results."""
    con = sqlite3.connect(file_uri(Path(path), "mode=ro"), uri=True)
    con.row_factory = sqlite3.Row
    try:
        out: dict[str, list[dict[str, Any]]] = {}
        present = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        for table in TABLES:
            if table not in present:  # an empty file, which no writer has filled yet
                continue
            rows = []
            for row in con.execute(f"SELECT * FROM {table}"):
                d = {k: v for k, v in dict(row).items() if k not in TIMING_COLUMNS}
                for k in ("config", "budget", "provenance", "metrics"):
                    if k in d:
                        d[k] = json.loads(d[k])
                if "metrics" in d:
                    d["metrics"] = {k: v for k, v in d["metrics"].items() if k not in TIMING_METRICS}
                rows.append(d)
            out[table] = sorted(rows, key=lambda d: json.dumps(d, sort_keys=True, default=str))
        return out
    finally:
        con.close()
