"""The results store: one embedded SQLite file (WAL mode) with a versioned schema and forward migrations.

Only the driver process writes (workers, local or Ray, send records back). Tables:

- `runs`: one row per run key (task x agent x seed x budget): status, error, timings, the full resolved
  config and the provenance (package versions, git commit, host, CPU/GPU, torch threads) as JSON.
- `evaluations`: one row per (run, env step): per-episode returns, lengths and successes as JSON lists,
  their mean/std, the success rate where the task has success, the overestimation bias, and the policy that
  ran where it was not the agent's current one (TD7's checkpoint, JSON). (`evaluations()`
  joins each with its run, including the run's HER spec, `her` in its config, None when off.)
  `(run_key, step)` is the primary key, so an evaluation can be replaced but never duplicated.
- `train_metrics`: training metrics at a coarser interval, one JSON object per (run, step).

A store written by a newer schema is refused (nothing is changed); an older one is migrated in place.
"""

from __future__ import annotations

import json
import math
import sqlite3
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from viac_bench.errors import UsageError

#: Status values of a run. `interrupted` (Ctrl-C, a lost worker) and `failed` runs are resumable.
STATUSES = ("pending", "running", "completed", "failed", "interrupted")

# Each entry moves the schema from version i to i + 1. Never edit a released entry: append a new one.
MIGRATIONS: tuple[str, ...] = (
    """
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
        run_key      TEXT NOT NULL REFERENCES runs (key) ON DELETE CASCADE,
        step         INTEGER NOT NULL,
        updates      INTEGER NOT NULL,
        wall_s       REAL NOT NULL,
        returns      TEXT NOT NULL,
        lengths      TEXT NOT NULL,
        successes    TEXT,
        return_mean  REAL NOT NULL,
        return_std   REAL NOT NULL,
        success_rate REAL,
        q_bias       REAL,
        PRIMARY KEY (run_key, step)
    ) WITHOUT ROWID;
    CREATE TABLE train_metrics (
        run_key TEXT NOT NULL REFERENCES runs (key) ON DELETE CASCADE,
        step    INTEGER NOT NULL,
        metrics TEXT NOT NULL,
        PRIMARY KEY (run_key, step)
    ) WITHOUT ROWID;
    """,
    # 2: which policy an evaluation ran, as JSON, from agents that evaluate another policy than the one they
    # train (TD7's checkpoints: `viac_bench.loop.EvalRecord.policy`); NULL: the agent's current policy.
    """
    ALTER TABLE evaluations ADD COLUMN policy TEXT;
    """,
)
SCHEMA_VERSION = len(MIGRATIONS)

DEFAULT_STORE = Path("viac-results") / "results.db"

#: Columns of `viac-bench results`, one row per evaluation.
RESULT_COLUMNS = (
    "run_key",
    "suite",
    "task",
    "agent",
    "her",
    "seed",
    "step",
    "return_mean",
    "return_std",
    "success_rate",
    "q_bias",
    "updates",
    "wall_s",
    "episodes",
    "policy",
)


@dataclass(frozen=True)
class RunRow:
    """A run as stored."""

    key: str
    suite: str
    task_id: str
    task_version: int
    agent: str
    config: dict[str, Any]
    seed: int
    budget: dict[str, Any]
    steps: int
    status: str
    error: str | None
    error_step: int | None
    progress_step: int
    attempts: int
    created_at: float
    started_at: float | None
    finished_at: float | None
    wall_s: float
    node: str | None
    provenance: dict[str, Any]


def _finite_or_none(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


class Store:
    """A handle on one results file. Use as a context manager or call `close()`."""

    def __init__(self, path: str | Path, *, create: bool = True) -> None:
        self.path = Path(path)
        if self.path.exists() and self.path.is_dir():
            raise UsageError(f"store path {str(self.path)!r} is a directory; give a file such as results.db")
        if not self.path.exists():
            if not create:
                raise UsageError(f"no store at {str(self.path)!r}; `viac-bench run` creates it")
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise UsageError(
                    f"cannot create the store's folder {str(self.path.parent)!r}: {exc}"
                ) from exc
        elif not _looks_like_sqlite(self.path):
            raise UsageError(f"{str(self.path)!r} is not a SQLite store (refusing to touch it)")
        try:
            self._db = sqlite3.connect(self.path, timeout=30.0, isolation_level=None)
            self._db.execute("PRAGMA journal_mode=WAL")
        except sqlite3.Error as exc:
            raise UsageError(f"cannot open the store {str(self.path)!r}: {exc}") from exc
        self._db.execute("PRAGMA foreign_keys=ON")
        self._db.execute("PRAGMA synchronous=NORMAL")
        self._db.row_factory = sqlite3.Row
        self._migrate()

    # --- schema -----------------------------------------------------------------------------------
    def _migrate(self) -> None:
        version = self._db.execute("PRAGMA user_version").fetchone()[0]
        if version > SCHEMA_VERSION:
            self._db.close()
            raise UsageError(
                f"store {str(self.path)!r} has schema version {version}, newer than this viac-bench reads "
                f"({SCHEMA_VERSION}); upgrade viac-bench (nothing was changed)"
            )
        if version == SCHEMA_VERSION:
            return
        try:
            with self.transaction():
                for i in range(version, SCHEMA_VERSION):
                    for statement in _statements(MIGRATIONS[i]):
                        self._db.execute(statement)
                self._db.execute(f"PRAGMA user_version={SCHEMA_VERSION}")
        except sqlite3.OperationalError as exc:
            raise UsageError(f"cannot write the store {str(self.path)!r}: {exc}") from exc

    @property
    def schema_version(self) -> int:
        return int(self._db.execute("PRAGMA user_version").fetchone()[0])

    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        self._db.execute("BEGIN IMMEDIATE")
        try:
            yield self._db
        except BaseException:
            self._db.execute("ROLLBACK")
            raise
        self._db.execute("COMMIT")

    def close(self) -> None:
        self._db.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def integrity_check(self) -> str:
        return str(self._db.execute("PRAGMA integrity_check").fetchone()[0])

    # --- runs -------------------------------------------------------------------------------------
    def upsert_run(
        self,
        *,
        key: str,
        suite: str,
        task_id: str,
        task_version: int,
        agent: str,
        config: Mapping[str, Any],
        seed: int,
        budget: Mapping[str, Any],
        provenance: Mapping[str, Any] | None = None,
    ) -> None:
        """Declare a planned run; an existing row keeps its status, evaluations and history."""
        with self.transaction() as db:
            db.execute(
                """INSERT INTO runs (key, suite, task_id, task_version, agent, config, seed, budget, steps,
                                     status, created_at, provenance)
                   VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, 'pending', ?, ?)
                   ON CONFLICT (key) DO UPDATE SET suite = excluded.suite""",
                (
                    key,
                    suite,
                    task_id,
                    task_version,
                    agent,
                    json.dumps(dict(config), sort_keys=True),
                    seed,
                    json.dumps(dict(budget), sort_keys=True),
                    int(budget["steps"]),
                    time.time(),
                    json.dumps(dict(provenance or {}), sort_keys=True),
                ),
            )

    def mark_running(
        self, key: str, *, node: str | None = None, provenance: Mapping[str, Any] | None = None
    ) -> None:
        with self.transaction() as db:
            db.execute(
                """UPDATE runs SET status = 'running', attempts = attempts + 1,
                       error = NULL, error_step = NULL, started_at = COALESCE(started_at, ?),
                       node = COALESCE(?, node), provenance = COALESCE(?, provenance)
                   WHERE key = ?""",
                (
                    time.time(),
                    node,
                    json.dumps(dict(provenance), sort_keys=True) if provenance else None,
                    key,
                ),
            )

    def set_progress(self, key: str, step: int, wall_s: float) -> None:
        with self.transaction() as db:
            db.execute("UPDATE runs SET progress_step = ?, wall_s = ? WHERE key = ?", (step, wall_s, key))

    def finish_run(
        self, key: str, status: str, *, error: str | None = None, error_step: int | None = None
    ) -> None:
        if status not in STATUSES:
            raise ValueError(f"unknown status {status!r}; valid: {', '.join(STATUSES)}")
        with self.transaction() as db:
            db.execute(
                "UPDATE runs SET status = ?, error = ?, error_step = ?, finished_at = ? WHERE key = ?",
                (status, error, error_step, time.time(), key),
            )

    def reset_run(self, key: str) -> None:
        """Forget a run's results (for `--force`): its evaluations and metrics go, the run row stays."""
        with self.transaction() as db:
            db.execute("DELETE FROM evaluations WHERE run_key = ?", (key,))
            db.execute("DELETE FROM train_metrics WHERE run_key = ?", (key,))
            db.execute(
                """UPDATE runs SET status = 'pending', error = NULL, error_step = NULL, progress_step = 0,
                       wall_s = 0, started_at = NULL, finished_at = NULL WHERE key = ?""",
                (key,),
            )

    def run(self, key: str) -> RunRow | None:
        row = self._db.execute("SELECT * FROM runs WHERE key = ?", (key,)).fetchone()
        return _run_row(row) if row else None

    def runs(self, *, suite: str | None = None, status: str | None = None) -> list[RunRow]:
        sql, args = "SELECT * FROM runs WHERE 1=1", []
        if suite is not None:
            sql, args = sql + " AND suite = ?", [*args, suite]
        if status is not None:
            sql, args = sql + " AND status = ?", [*args, status]
        return [_run_row(r) for r in self._db.execute(sql + " ORDER BY suite, task_id, agent, seed", args)]

    # --- evaluations ------------------------------------------------------------------------------
    def add_evaluation(
        self,
        run_key: str,
        *,
        step: int,
        updates: int,
        wall_s: float,
        returns: Sequence[float],
        lengths: Sequence[int],
        successes: Sequence[bool] | None = None,
        q_bias: float | None = None,
        policy: Mapping[str, Any] | None = None,
    ) -> None:
        """Store one evaluation; one already stored at the same step is replaced (a resumed run). `policy`:
        which policy ran, where it was not the agent's current one (None)."""
        if not returns or len(returns) != len(lengths):
            raise ValueError("an evaluation needs one length per episode return, and at least one episode")
        n = len(returns)
        mean = sum(returns) / n
        std = math.sqrt(sum((r - mean) ** 2 for r in returns) / n)
        rate = None if successes is None else sum(bool(s) for s in successes) / len(successes)
        with self.transaction() as db:
            db.execute(
                """INSERT OR REPLACE INTO evaluations
                   (run_key, step, updates, wall_s, returns, lengths, successes, return_mean, return_std,
                    success_rate, q_bias, policy) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)""",
                (
                    run_key,
                    step,
                    updates,
                    wall_s,
                    json.dumps([float(r) for r in returns]),
                    json.dumps([int(x) for x in lengths]),
                    None if successes is None else json.dumps([bool(s) for s in successes]),
                    mean,
                    std,
                    rate,
                    _finite_or_none(q_bias),
                    None if policy is None else json.dumps(dict(policy), sort_keys=True),
                ),
            )

    def add_train_metrics(self, run_key: str, step: int, metrics: Mapping[str, float]) -> None:
        clean = {k: _finite_or_none(float(v)) for k, v in metrics.items()}
        with self.transaction() as db:
            db.execute(
                "INSERT OR REPLACE INTO train_metrics (run_key, step, metrics) VALUES (?, ?, ?)",
                (run_key, step, json.dumps(clean, sort_keys=True)),
            )

    def truncate_after(self, run_key: str, step: int) -> int:
        """Drop what a run recorded after env step `step` (its checkpoint): a resumed run redoes it."""
        with self.transaction() as db:
            n = db.execute("DELETE FROM evaluations WHERE run_key = ? AND step > ?", (run_key, step)).rowcount
            db.execute("DELETE FROM train_metrics WHERE run_key = ? AND step > ?", (run_key, step))
        return int(n)

    def evaluations(self, run_key: str | None = None) -> list[dict[str, Any]]:
        """Evaluation rows joined with their run (the `results` table), ordered by run and step."""
        sql = """SELECT e.*, r.suite, r.task_id AS task, r.agent, json_extract(r.config, '$.her') AS her,
                        r.seed FROM evaluations e JOIN runs r ON r.key = e.run_key"""
        args: list[Any] = []
        if run_key is not None:
            sql, args = sql + " WHERE e.run_key = ?", [run_key]
        rows = []
        for r in self._db.execute(sql + " ORDER BY r.suite, r.task_id, r.agent, r.seed, e.step", args):
            d = dict(r)
            for k in ("returns", "lengths", "successes", "policy"):
                d[k] = json.loads(d[k]) if d[k] is not None else None
            d["episodes"] = len(d["returns"])
            rows.append(d)
        return rows

    def train_metrics(self, run_key: str) -> list[tuple[int, dict[str, float | None]]]:
        cur = self._db.execute(
            "SELECT step, metrics FROM train_metrics WHERE run_key = ? ORDER BY step", (run_key,)
        )
        return [(int(s), json.loads(m)) for s, m in cur]


#: What records when or where a run ran rather than what it computed: two stores of the same runs (on two
#: executors, say) differ only in these. Columns of any table, and keys of a train_metrics JSON object.
TIMING_COLUMNS = frozenset({"created_at", "started_at", "finished_at", "wall_s", "node"})
TIMING_METRICS = frozenset({"steps_per_s"})


def contents_without_timings(path: str | Path) -> dict[str, list[dict[str, Any]]]:
    """Every row of every table of the store at `path` (read only), JSON decoded, sorted, without
    `TIMING_COLUMNS` and `TIMING_METRICS`: equal for two stores that hold the same results."""
    con = sqlite3.connect(f"file:{Path(path)}?mode=ro", uri=True)
    con.row_factory = sqlite3.Row
    try:
        out: dict[str, list[dict[str, Any]]] = {}
        for table in ("runs", "evaluations", "train_metrics"):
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


def _statements(script: str) -> list[str]:
    return [s.strip() for s in script.split(";") if s.strip()]


def _looks_like_sqlite(path: Path) -> bool:
    try:
        with path.open("rb") as f:
            head = f.read(16)
    except OSError as exc:
        raise UsageError(f"cannot read the store {str(path)!r}: {exc}") from exc
    return head == b"SQLite format 3\x00" or head == b""


def _run_row(row: sqlite3.Row) -> RunRow:
    d = dict(row)
    for k in ("config", "budget", "provenance"):
        d[k] = json.loads(d[k])
    return RunRow(**d)
