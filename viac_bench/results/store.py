"""The results store: one embedded SQLite file (WAL mode) with a versioned schema and forward migrations.

Only the driver process writes (workers, local or Ray, send records back). Tables:

- `runs`: one row per run key (task x agent x seed x budget): status, error, timings, the full resolved
  config and the provenance (package versions, git commit, host, CPU/GPU, torch threads) as JSON.
- `evaluations`: one row per (run, env step): per-episode returns, lengths and successes as JSON lists,
  their mean/std, the success rate where the task has success, the overestimation bias, and the policy that
  ran where it was not the agent's current one (TD7's checkpoint, JSON); on multi-agent tasks, each
  agent's return per episode beside the team's (JSON, NULL for single-agent tasks). (`evaluations()`
  joins each with its run, including the run's HER spec, `her` in its config, None when off.)
  `(run_key, step)` is the primary key, so an evaluation can be replaced but never duplicated.
- `train_metrics`: training metrics at a coarser interval, one JSON object per (run, step).
- `attempts`: one row per (run, attempt): when it started, from which env step, its provenance (as
  `runs.provenance` holds the last attempt's) and, where the checkout had local changes, their diff (the
  provenance names its SHA-256). `attempts()` reads them.

A store written by a newer schema is refused (nothing is changed); an older one is migrated in place by a
writer, and read by a reader through a migrated in-memory copy (the file is never written).

Safety rules (each tested in tests/test_store.py and tests/test_reliability.py):
- One writer: a writing `Store` holds an exclusive `flock` on the store file itself, so every path to it (a
  symlink, a hard link, a bind mount) meets the same lock; a second writer is refused in one line. The lock
  is taken before SQLite opens the file and released after SQLite closed it (closing any other descriptor of
  the file would drop SQLite's own POSIX locks).
- Readers never write: `Store(path, read_only=True)` opens `file:...?mode=ro` (no journal, no schema, no
  journal-mode switch; beside a WAL store SQLite may create the empty `-wal`/`-shm` any reader needs); a WAL
  store in a read-only folder whose WAL was checkpointed is read `immutable`.
- A file that is not viac-bench's (another program's SQLite database, a device, a newer or a negative
  schema version) is refused in one line, untouched.
- A store is the main file *and* its `-wal`: a writer checkpoints the WAL into the main file when it closes,
  and `backup()` (`viac-bench backup`) copies a live store through SQLite's backup API.
- Faults are one line (`viac_bench.contracts.errors.FaultError`, exit 1): a full disk, a write lock held
elsewhere for
  more than `lock_timeout` seconds (writes retry with backoff until then), a damaged file. A failed write
  is rolled back whole, so what was stored before stays.
- A run's evaluations follow the budget's schedule (`evaluation_steps`): `coverage()` says which a run
  holds, so "completed" can mean every evaluation of the budget is stored.

Besides the schema, a run's identity can need migrating: its key hashes its agent spec and config, and a
config field added since the run, or a default that changed, makes today's plan of the same computation
another key (the run would be trained again). `Store.rekey` moves such runs, with every record, to the
identity today's code gives them (`viac_bench.core.agentspec.restate` and `viac_bench.run.plan.run_key`)
and keeps the former one in their provenance (`FORMER_IDENTITIES`).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import math
import numbers
import os
import reprlib
import sqlite3
import stat
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from viac_bench.contracts.errors import FaultError, UsageError, one_line
from viac_bench.results.rows import (
    DamagedRow,
    check_attempt,
    check_budget,
    check_evaluation,
    check_metrics,
    check_object,
    check_run,
)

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
    # train (TD7's checkpoints: `viac_bench.run.loop.EvalRecord.policy`); NULL: the agent's current policy.
    """
    ALTER TABLE evaluations ADD COLUMN policy TEXT;
    """,
    # 3: multi-agent tasks' per-agent returns, as JSON: per episode, each agent's return in the task's agent
    # order (`viac_bench.run.events.EvalRecord.agent_returns`); NULL for single-agent tasks.
    """
    ALTER TABLE evaluations ADD COLUMN agent_returns TEXT;
    """,
    # 4: every attempt's provenance, not only the last one's (a resumed run can move to another commit or
    # machine): one row per (run, attempt), with the env step it started from and, for an attempt from a
    # checkout with local changes, its diff. A run stored before keeps its last attempt's provenance (all
    # that was kept), as that attempt's row, marked `"recorded": "migrated"`; `runs.provenance` is unchanged.
    """
    CREATE TABLE attempts (
        run_key    TEXT NOT NULL REFERENCES runs (key) ON DELETE CASCADE,
        attempt    INTEGER NOT NULL,
        started_at REAL,
        from_step  INTEGER,
        provenance TEXT NOT NULL,
        dirty_diff TEXT,
        PRIMARY KEY (run_key, attempt)
    ) WITHOUT ROWID;
    INSERT INTO attempts (run_key, attempt, started_at, from_step, provenance)
        SELECT key, attempts, NULL, NULL,
               json_set(json_remove(provenance, '$.former_identities'), '$.recorded', 'migrated')
        FROM runs
        WHERE attempts > 0
            AND CASE WHEN json_valid(provenance) THEN json_type(provenance) = 'object' ELSE 0 END
            AND json_remove(provenance, '$.former_identities') != '{}';
    """,
)
SCHEMA_VERSION = len(MIGRATIONS)

DEFAULT_STORE = Path("viac-results") / "results.db"

#: Seconds a write waits for a write lock that another process holds (retrying with backoff) before the
#: store reports a fault; `VIAC_BENCH_STORE_TIMEOUT` overrides it.
LOCK_TIMEOUT = 300.0
TIMEOUT_VAR = "VIAC_BENCH_STORE_TIMEOUT"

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
    "agent_returns",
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


@dataclass(frozen=True)
class Attempt:
    """One attempt of a run as stored (`attempts`): a fresh start or a resume from a checkpoint."""

    attempt: int
    """1 for the run's first attempt, then one more for each start or resume."""
    started_at: float | None
    """Seconds since the epoch; None for an attempt a store migration recorded (not known)."""
    from_step: int | None
    """The env step it started from (0: from scratch); None where the migration recorded it."""
    provenance: dict[str, Any]
    """What `viac_bench.run.provenance.provenance` recorded for it (`"recorded": "migrated"` where a
    migration kept it, the last attempt of a run stored before attempts had rows)."""
    dirty_diff: str | None = None
    """The checkout's local changes (`git diff HEAD`), where it had any and they were asked for."""


@dataclass(frozen=True)
class RunIdentity:
    """What names a run in the store: its key, and the agent spec and config that the key hashes with the
    task, seed and budget (`viac_bench.run.plan.run_key`)."""

    key: str
    agent: str
    config: Mapping[str, Any]


#: The provenance entry in which a run moved by `Store.rekey` keeps the identities it was stored under before,
#: oldest first: each ``{"key", "agent", "config", "why", "at"}`` (``at``: seconds since the epoch).
FORMER_IDENTITIES = "former_identities"

#: The provenance entry that carries a dirty attempt's diff from the worker to the store
#: (`viac_bench.run.provenance`), which keeps it in the attempt's row of `attempts`, not in the JSON.
DIRTY_DIFF = "git_dirty_diff"


def _finite_or_none(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def evaluation_steps(steps: int, eval_every: int, upto: int | None = None) -> list[int]:
    """The env steps at which a run of `steps` evaluates (`viac_bench.run.loop.run_one`): every `eval_every`
    steps and at the end; only those <= `upto` when given."""
    last = steps if upto is None else min(upto, steps)
    out = list(range(eval_every, last + 1, eval_every))
    if last == steps and steps % eval_every:
        out.append(steps)
    return out


@dataclass(frozen=True)
class Coverage:
    """Which of its budget's evaluations a run holds in the store."""

    stored: int
    """Evaluations of the schedule that are stored."""
    expected: int
    """Evaluations the budget defines (`evaluation_steps`)."""
    covered_step: int
    """The largest env step up to which every evaluation is stored (0: not even the first)."""
    missing: tuple[int, ...]
    """The first few missing evaluation steps (empty when complete)."""

    @property
    def complete(self) -> bool:
        return self.stored == self.expected


def _coverage(budget: Mapping[str, Any], have: set[int]) -> Coverage:
    if "eval_every" not in budget:  # a run declared without a schedule: what is stored is all there is
        return Coverage(len(have), len(have), max(have, default=0), ())
    schedule = evaluation_steps(int(budget["steps"]), int(budget["eval_every"]))
    missing = [s for s in schedule if s not in have]
    if not missing:
        return Coverage(len(schedule), len(schedule), schedule[-1] if schedule else 0, ())
    first = schedule.index(missing[0])
    covered = schedule[first - 1] if first else 0
    return Coverage(len(schedule) - len(missing), len(schedule), covered, tuple(missing[:5]))


def store_timeout() -> float:
    """`LOCK_TIMEOUT`, or `VIAC_BENCH_STORE_TIMEOUT` (seconds) when set; a bad value is a `UsageError`."""
    raw = os.environ.get(TIMEOUT_VAR)
    if raw is None:
        return LOCK_TIMEOUT
    try:
        value = float(raw)
    except ValueError:
        value = float("nan")
    if not math.isfinite(value) or value < 0:
        raise UsageError(f"{TIMEOUT_VAR}={raw!r} must be a number of seconds >= 0, e.g. {LOCK_TIMEOUT:g}")
    return value


class Store:
    """A handle on one results file. Use as a context manager or call `close()`.

    `read_only=True` (every read command) opens it with SQLite's `mode=ro` and changes nothing, not even
    its journal mode; otherwise the handle writes, holds the one-writer lock (`UsageError` when another
    process has it) and creates the file when `create` (default)."""

    def __init__(
        self,
        path: str | Path,
        *,
        create: bool = True,
        read_only: bool = False,
        lock_timeout: float | None = None,
    ) -> None:
        self.path = Path(path)
        self.read_only = read_only
        self.lock_timeout = store_timeout() if lock_timeout is None else lock_timeout
        self._lock_fd: int | None = None
        _check_path(self.path, create=create and not read_only)
        if read_only:
            self._db = _connect_read_only(self.path)
        else:
            self._lock_fd = _lock_writer(self.path)
            try:
                self._db = sqlite3.connect(
                    file_uri(self.path), uri=True, timeout=min(5.0, self.lock_timeout), isolation_level=None
                )
            except sqlite3.Error as exc:
                self._unlock()
                raise UsageError(f"cannot open the store {str(self.path)!r}: {exc}") from exc
        try:
            with self._guard():
                self._db.row_factory = sqlite3.Row
                self._check_schema()
                if read_only and self._older():
                    self._db = _migrated_copy(self._db)
                if not read_only:
                    self._db.execute("PRAGMA journal_mode=WAL")
                    self._db.execute("PRAGMA synchronous=NORMAL")
                self._db.execute("PRAGMA foreign_keys=ON")
                if not read_only:
                    self._migrate()
        except BaseException:
            self.close(checkpoint=False)
            raise

    # --- schema -----------------------------------------------------------------------------------
    def _check_schema(self) -> None:
        """Refuse, before anything is written, a file that is not a viac-bench store or is newer."""
        version = int(self._db.execute("PRAGMA user_version").fetchone()[0])
        tables = {r[0] for r in self._db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        where = f"{str(self.path)!r}"
        if version > SCHEMA_VERSION:
            raise UsageError(
                f"store {where} has schema version {version}, newer than this viac-bench reads "
                f"({SCHEMA_VERSION}); upgrade viac-bench (nothing was changed)"
            )
        if version < 0 or (version > 0 and "runs" not in tables):
            raise UsageError(
                f"{where} is not a viac-bench store (schema version {version}, tables: "
                f"{', '.join(sorted(tables)) or 'none'}); refusing to touch it"
            )
        if version == 0 and tables:
            raise UsageError(
                f"{where} is a SQLite database of another program (tables: {', '.join(sorted(tables)[:5])}), "
                "not a viac-bench store; refusing to touch it"
            )
        if version == 0 and self.read_only:
            raise UsageError(
                f"{where} is an empty file, not a viac-bench store yet; `viac-bench run` fills it"
            )

    def _older(self) -> bool:
        return 0 < int(self._db.execute("PRAGMA user_version").fetchone()[0]) < SCHEMA_VERSION

    def _migrate(self) -> None:
        version = self._db.execute("PRAGMA user_version").fetchone()[0]
        if version == SCHEMA_VERSION:
            return
        with self.transaction():
            _apply_migrations(self._db, version)

    @property
    def schema_version(self) -> int:
        with self._guard():
            return int(self._db.execute("PRAGMA user_version").fetchone()[0])

    @contextmanager
    def _guard(self) -> Iterator[None]:
        """SQLite's errors as one-line `FaultError`s naming the store (`_fault`)."""
        try:
            yield
        except sqlite3.Error as exc:
            raise _fault(self.path, exc, self.lock_timeout) from exc

    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """One write transaction (BEGIN IMMEDIATE), committed whole or rolled back whole. A write lock held
        by another process is waited for, retrying with backoff, up to `lock_timeout` seconds."""
        if self.read_only:
            raise RuntimeError("a read-only store handle cannot write")
        self._begin()
        try:
            with self._guard():
                yield self._db
                self._db.execute("COMMIT")
        except BaseException:
            if self._db.in_transaction:  # SQLite may already have rolled back (a full disk does)
                with contextlib.suppress(sqlite3.Error):
                    self._db.execute("ROLLBACK")
            raise

    def _begin(self) -> None:
        deadline = time.monotonic() + self.lock_timeout
        pause = 0.05
        while True:
            try:
                self._db.execute("BEGIN IMMEDIATE")
                return
            except sqlite3.OperationalError as exc:
                busy = getattr(exc, "sqlite_errorname", "").startswith(("SQLITE_BUSY", "SQLITE_LOCKED"))
                if not busy or time.monotonic() >= deadline:
                    raise _fault(self.path, exc, self.lock_timeout) from exc
            time.sleep(min(pause, max(0.0, deadline - time.monotonic())))
            pause = min(pause * 2, 2.0)

    def close(self, *, checkpoint: bool = True) -> None:
        """Close; a writer first copies the WAL into the main file (so the main file alone is the store)."""
        db = getattr(self, "_db", None)
        if db is not None:
            if checkpoint and not self.read_only:
                with contextlib.suppress(sqlite3.Error):  # a reader still open keeps part of it: harmless
                    db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
            db.close()
            self._db = None  # type: ignore[assignment]
        self._unlock()

    def _unlock(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # after SQLite closed the file: see the module docstring
            self._lock_fd = None

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def integrity_check(self) -> str:
        with self._guard():
            return str(self._db.execute("PRAGMA integrity_check").fetchone()[0])

    def backup(self, dest: str | Path) -> None:
        """A consistent copy of the store (main file and WAL) as one new file at `dest`, through SQLite's
        backup API: safe while a run writes. `dest` must not exist; it is written beside and renamed."""
        dest = Path(dest)
        if dest.exists():
            raise UsageError(f"{str(dest)!r} exists; give a new file for the copy")
        tmp = dest.with_name(f".{dest.name}.{os.getpid()}.tmp")
        try:
            out = sqlite3.connect(file_uri(tmp), uri=True)
            try:
                with self._guard():
                    self._db.backup(out)
                out.execute("PRAGMA journal_mode=DELETE")  # one self-contained file
            finally:
                out.close()
            os.replace(tmp, dest)
        except (OSError, sqlite3.Error) as exc:
            tmp.unlink(missing_ok=True)
            raise FaultError(f"cannot write the copy {str(dest)!r}: {one_line(str(exc))}") from exc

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
            _mark_running(db, key, node, provenance)

    def set_progress(self, key: str, step: int, wall_s: float) -> None:
        with self.transaction() as db:
            db.execute("UPDATE runs SET progress_step = ?, wall_s = ? WHERE key = ?", (step, wall_s, key))

    def finish_run(
        self, key: str, status: str, *, error: str | None = None, error_step: int | None = None
    ) -> None:
        if status not in STATUSES:
            raise ValueError(f"unknown status {status!r}; valid: {', '.join(STATUSES)}")
        error = None if error is None else one_line(error)  # one plain line, whatever raised it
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
        with self._guard():
            row = self._db.execute("SELECT * FROM runs WHERE key = ?", (key,)).fetchone()
        return _run_row(row, str(self.path)) if row else None

    def runs(self, *, suite: str | None = None, status: str | None = None) -> list[RunRow]:
        sql, args = "SELECT * FROM runs WHERE 1=1", list[str]()
        if suite is not None:
            sql, args = sql + " AND suite = ?", [*args, suite]
        if status is not None:
            sql, args = sql + " AND status = ?", [*args, status]
        with self._guard():
            rows = self._db.execute(sql + " ORDER BY suite, task_id, agent, seed", args).fetchall()
        return [_run_row(r, str(self.path)) for r in rows]

    def _select(self, sql: str, column: str, keys: Sequence[str] | None) -> list[Any]:
        """The rows of `sql` (a SELECT without WHERE), all of them or those whose `column` is one of `keys`,
        in chunks: SQLite bounds the parameters of one statement."""
        if keys is None:
            return list(self._db.execute(sql).fetchall())
        rows: list[Any] = []
        for i in range(0, len(keys), 500):
            chunk = list(keys[i : i + 500])
            marks = ", ".join("?" * len(chunk))
            rows += self._db.execute(f"{sql} WHERE {column} IN ({marks})", chunk).fetchall()
        return rows

    def coverage(self, keys: Sequence[str] | None = None) -> dict[str, Coverage]:
        """Per run (of `keys`, default all): which evaluations of its budget's schedule are stored."""
        with self._guard():
            budgets = dict(self._select("SELECT key, budget FROM runs", "key", keys))
            found = self._select("SELECT run_key, step FROM evaluations", "run_key", keys)
        where = str(self.path)
        stored: dict[str, set[int]] = {}
        for key, step in found:
            if not (isinstance(step, int) and step >= 0):
                raise DamagedRow(where, key, "step", f"is {step!r}, not an integer >= 0")
            stored.setdefault(key, set()).add(step)
        return {
            key: _coverage(check_budget(where, key, b), stored.get(key, set())) for key, b in budgets.items()
        }

    def attempts(self, keys: Sequence[str] | None = None, *, diffs: bool = False) -> dict[str, list[Attempt]]:
        """Each run's attempts (of `keys`, default all), in order; `diffs`: with their dirty diffs (text
        that can be long, so left out unless asked for)."""
        columns = "run_key, attempt, started_at, from_step, provenance" + (", dirty_diff" if diffs else "")
        with self._guard():
            rows = self._select(f"SELECT {columns} FROM attempts", "run_key", keys)
        out: dict[str, list[Attempt]] = {}
        for row in rows:
            d = check_attempt(str(self.path), dict(row))
            out.setdefault(str(d.pop("run_key")), []).append(Attempt(**d))
        for found in out.values():
            found.sort(key=lambda a: a.attempt)
        return out

    def damaged(self, keys: Sequence[str]) -> dict[str, str]:
        """The runs of `keys` whose stored rows a reader cannot trust (`DamagedRow`: its run row, its
        evaluations or its training metrics), each with its one-line reason. Read run by run, so one damaged
        run hides no other."""
        out: dict[str, str] = {}
        for key in keys:
            try:
                if self.run(key) is not None:
                    self.coverage([key])
                    self.evaluations(key)
                    self.train_metrics(key)
            except DamagedRow as exc:
                out[key] = str(exc)
        return out

    def completed(self, keys: Sequence[str]) -> set[str]:
        """The runs of `keys` that are complete: marked completed, and holding every evaluation of their
        budget (a run marked completed with one missing is not: a store written before that rule)."""
        coverage = self.coverage(keys)
        done = set()
        for key in coverage:
            row = self.run(key)
            if row is not None and row.status == "completed" and coverage[key].complete:
                done.add(key)
        return done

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
        agent_returns: Sequence[Sequence[float]] | None = None,
    ) -> None:
        """Store one evaluation; one already stored at the same step is replaced (a resumed run). `policy`:
        which policy ran, where it was not the agent's current one (None). `agent_returns`: multi-agent
        tasks' per-episode returns of each agent, in the task's agent order (None: a single-agent task);
        ValueError unless one list of finite returns per episode of `returns`, all of one length."""
        fields = {"step": step, "updates": updates, "wall_s": wall_s, "returns": returns, "lengths": lengths}
        extra = {"successes": successes, "q_bias": q_bias, "policy": policy, "agent_returns": agent_returns}
        row = evaluation_row(run_key, {**fields, **extra})
        with self.transaction() as db:
            db.execute(_INSERT_EVALUATION, row)

    def add_train_metrics(self, run_key: str, step: int, metrics: Mapping[str, float]) -> None:
        with self.transaction() as db:
            db.execute(_INSERT_METRICS, metrics_row(run_key, step, metrics))

    def resume_run(
        self,
        key: str,
        step: int,
        *,
        evaluations: Sequence[Mapping[str, Any]] = (),
        train_metrics: Sequence[tuple[int, Mapping[str, float]]] = (),
        wall_s: float = 0.0,
        node: str | None = None,
        provenance: Mapping[str, Any] | None = None,
    ) -> None:
        """A run (re)starts from its checkpoint at env step `step`, in one transaction: what the store holds
        after `step` goes (the run redoes it), the records the checkpoint carries up to `step` are stored
        (replacing equal ones; `add_evaluation`'s keywords, and (step, metrics) pairs), and the run is marked
        running at `step` after `wall_s` training seconds. So a store that lagged behind the checkpoint (a
        driver killed, a lost WAL) catches up."""
        with self.transaction() as db:
            db.execute("DELETE FROM evaluations WHERE run_key = ? AND step > ?", (key, step))
            db.execute("DELETE FROM train_metrics WHERE run_key = ? AND step > ?", (key, step))
            for e in evaluations:
                db.execute(_INSERT_EVALUATION, evaluation_row(key, e))
            for s, metrics in train_metrics:
                db.execute(_INSERT_METRICS, metrics_row(key, s, metrics))
            db.execute("UPDATE runs SET progress_step = ?, wall_s = ? WHERE key = ?", (step, wall_s, key))
            _mark_running(db, key, node, provenance)

    def truncate_after(self, run_key: str, step: int) -> int:
        """Drop what a run recorded after env step `step` (its checkpoint): a resumed run redoes it."""
        with self.transaction() as db:
            n = db.execute("DELETE FROM evaluations WHERE run_key = ? AND step > ?", (run_key, step)).rowcount
            db.execute("DELETE FROM train_metrics WHERE run_key = ? AND step > ?", (run_key, step))
        return int(n)

    def evaluations(self, run_key: str | None = None) -> list[dict[str, Any]]:
        """Evaluation rows joined with their run (the `results` table), ordered by run and step."""
        sql = """SELECT e.*, r.suite, r.task_id AS task, r.agent, r.config AS run_config, r.seed
                 FROM evaluations e JOIN runs r ON r.key = e.run_key"""
        args: list[Any] = []
        if run_key is not None:
            sql, args = sql + " WHERE e.run_key = ?", [run_key]
        out = []
        with self._guard():
            found = self._db.execute(
                sql + " ORDER BY r.suite, r.task_id, r.agent, r.seed, e.step", args
            ).fetchall()
        for r in found:
            d = check_evaluation(str(self.path), dict(r))  # checked: a damaged row is one DamagedRow line
            d["her"] = check_object(str(self.path), d["run_key"], "config", d.pop("run_config")).get("her")
            d["episodes"] = len(d["returns"])
            out.append(d)
        return out

    def train_metrics(self, run_key: str) -> list[tuple[int, dict[str, float | None]]]:
        with self._guard():
            cur = self._db.execute(
                "SELECT step, metrics FROM train_metrics WHERE run_key = ? ORDER BY step", (run_key,)
            ).fetchall()
        return [check_metrics(str(self.path), run_key, s, m) for s, m in cur]

    # --- identities -------------------------------------------------------------------------------
    def rekey(self, moves: Mapping[str, RunIdentity], *, why: str) -> None:
        """Move runs to new identities, in one transaction: `moves` maps a stored run's key to the key,
        agent and config it is stored under from now on.

        A data migration, for runs whose stored identity is no longer the one today's code gives the same
        computation (a config field added since the run, a default that changed: see
        `viac_bench.core.agentspec.restate`), so that a campaign that plans them finds them complete instead
        of training them again. Nothing else changes: every column of the run, every evaluation and every
        training record stays as stored and follows the run to its new key; the identity it leaves is
        appended to its provenance under `FORMER_IDENTITIES` (with `why` and the time), so the move can be
        traced and undone. Refused whole (`UsageError`, nothing changed) when a key of `moves` is not stored,
        or a new key is stored already or given twice (two runs cannot share a key)."""
        targets = [m.key for old, m in moves.items() if m.key != old]
        twice = sorted({k for k in targets if targets.count(k) > 1})
        if twice:
            raise UsageError(f"rekey: two runs would both move to key {twice[0]}")
        with self.transaction() as db:
            for old, new in moves.items():
                row = db.execute("SELECT * FROM runs WHERE key = ?", (old,)).fetchone()
                if row is None:
                    raise UsageError(f"rekey: no run {old} in the store {str(self.path)!r}")
                if new.key != old and db.execute("SELECT 1 FROM runs WHERE key = ?", (new.key,)).fetchone():
                    raise UsageError(
                        f"rekey: run {old} cannot move to key {new.key}: a run is stored under it already "
                        "(the same run made again?); nothing was changed"
                    )
                provenance = json.loads(row["provenance"])
                former = {"key": old, "agent": row["agent"], "config": json.loads(row["config"])}
                history = [*provenance.get(FORMER_IDENTITIES, []), {**former, "why": why, "at": time.time()}]
                values = {
                    **dict(row),
                    "key": new.key,
                    "agent": new.agent,
                    "config": json.dumps(dict(new.config), sort_keys=True),
                    "provenance": json.dumps({**provenance, FORMER_IDENTITIES: history}, sort_keys=True),
                }
                if new.key == old:
                    db.execute(
                        "UPDATE runs SET agent = ?, config = ?, provenance = ? WHERE key = ?",
                        (values["agent"], values["config"], values["provenance"], old),
                    )
                    continue
                # The new row first, then its records, then the old row: the foreign keys hold throughout,
                # and deleting the old row cascades to nothing.
                columns = ", ".join(values)
                marks = ", ".join("?" * len(values))
                db.execute(f"INSERT INTO runs ({columns}) VALUES ({marks})", tuple(values.values()))
                for table in ("evaluations", "train_metrics", "attempts"):
                    db.execute(f"UPDATE {table} SET run_key = ? WHERE run_key = ?", (new.key, old))
                db.execute("DELETE FROM runs WHERE key = ?", (old,))


#: What records when or where a run ran rather than what it computed: two stores of the same runs (on two
#: executors, say) differ only in these. Columns of any table, and keys of a train_metrics JSON object.
TIMING_COLUMNS = frozenset({"created_at", "started_at", "finished_at", "wall_s", "node"})
TIMING_METRICS = frozenset({"steps_per_s"})


def contents_without_timings(path: str | Path) -> dict[str, list[dict[str, Any]]]:
    """Every row of every table of the store at `path` (read only, as stored: a table its schema does not
    have yet is absent), JSON decoded, sorted, without `TIMING_COLUMNS` and `TIMING_METRICS`: equal for two
    stores that hold the same results."""
    con = sqlite3.connect(file_uri(Path(path), "mode=ro"), uri=True)
    con.row_factory = sqlite3.Row
    try:
        out: dict[str, list[dict[str, Any]]] = {}
        present = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        for table in ("runs", "evaluations", "train_metrics", "attempts"):
            if table not in present:  # a store of an older schema, read as it is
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


def _migrated_copy(db: sqlite3.Connection) -> sqlite3.Connection:
    """An in-memory copy of a read-only store of an older schema, migrated to this one, so read commands
    see every store as the current schema without writing the file (stores are megabytes: the copy is
    cheap). `db` is closed."""
    memory = sqlite3.connect(":memory:", isolation_level=None)
    db.backup(memory)
    db.close()
    memory.row_factory = sqlite3.Row
    memory.execute("BEGIN")
    _apply_migrations(memory, int(memory.execute("PRAGMA user_version").fetchone()[0]))
    memory.execute("COMMIT")
    return memory


def _apply_migrations(db: sqlite3.Connection, version: int) -> None:
    """Move `db` from schema `version` to this one, inside the caller's transaction."""
    for i in range(version, SCHEMA_VERSION):
        for statement in _statements(MIGRATIONS[i]):
            db.execute(statement)
    db.execute(f"PRAGMA user_version={SCHEMA_VERSION}")


def _statements(script: str) -> list[str]:
    return [s.strip() for s in script.split(";") if s.strip()]


_INSERT_EVALUATION = """INSERT OR REPLACE INTO evaluations
    (run_key, step, updates, wall_s, returns, lengths, successes, return_mean, return_std, success_rate,
     q_bias, policy, agent_returns) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)"""
_INSERT_METRICS = "INSERT OR REPLACE INTO train_metrics (run_key, step, metrics) VALUES (?, ?, ?)"


def evaluation_row(run_key: str, e: Mapping[str, Any]) -> tuple[Any, ...]:
    """The `evaluations` row of one evaluation, `e` holding `add_evaluation`'s keywords (KeyError, TypeError
    or ValueError when they are malformed: what a resumed checkpoint carries is checked with it)."""
    returns, lengths, successes = e["returns"], e["lengths"], e.get("successes")
    if not returns or len(returns) != len(lengths):
        raise ValueError("an evaluation needs one length per episode return, and at least one episode")
    n = len(returns)
    mean = sum(returns) / n
    std = math.sqrt(sum((r - mean) ** 2 for r in returns) / n)
    rate = None if successes is None else sum(bool(s) for s in successes) / len(successes)
    policy = e.get("policy")
    return (
        run_key,
        e["step"],
        e["updates"],
        e["wall_s"],
        json.dumps([float(r) for r in returns]),
        json.dumps([int(x) for x in lengths]),
        None if successes is None else json.dumps([bool(s) for s in successes]),
        mean,
        std,
        rate,
        _finite_or_none(e.get("q_bias")),
        None if policy is None else json.dumps(dict(policy), sort_keys=True),
        _agent_returns_json(e.get("agent_returns"), n),
    )


def _agent_returns_json(agent_returns: Any, episodes: int) -> str | None:
    """The `agent_returns` column of an evaluation of `episodes` episodes (None stays NULL); a one-line
    ValueError naming the bad value unless it holds one list of finite returns per episode, all as long."""
    if agent_returns is None:
        return None
    if not _is_list(agent_returns) or len(agent_returns) != episodes:
        raise ValueError(
            f"agent_returns must hold one list of agent returns per episode ({episodes}), got "
            f"{reprlib.repr(agent_returns)}"
        )
    for i, episode in enumerate(agent_returns):
        if not _is_list(episode) or not episode:
            raise ValueError(
                f"agent_returns[{i}] must be a list of one return per agent, got {reprlib.repr(episode)}"
            )
        if len(episode) != len(agent_returns[0]):
            raise ValueError(
                f"agent_returns[{i}] holds the returns of {len(episode)} agent(s), agent_returns[0] of "
                f"{len(agent_returns[0])}: {reprlib.repr(episode)}"
            )
        for j, r in enumerate(episode):
            if isinstance(r, bool) or not isinstance(r, numbers.Real) or not math.isfinite(r):
                raise ValueError(f"agent_returns[{i}][{j}] must be a finite number, got {reprlib.repr(r)}")
    return json.dumps([[float(r) for r in episode] for episode in agent_returns])


def _is_list(x: Any) -> bool:
    return isinstance(x, Sequence) and not isinstance(x, (str, bytes))


def metrics_row(run_key: str, step: int, metrics: Mapping[str, float]) -> tuple[Any, ...]:
    """The `train_metrics` row of one training record (TypeError or ValueError when malformed)."""
    clean = {k: _finite_or_none(float(v)) for k, v in metrics.items()}
    return (run_key, step, json.dumps(clean, sort_keys=True))


def _mark_running(
    db: sqlite3.Connection, key: str, node: str | None, provenance: Mapping[str, Any] | None
) -> None:
    """A new attempt of run `key` starts (at its `progress_step`): the run is marked running, and the
    attempt's provenance becomes the run's (keeping the run's former identities) and gets its own row in
    `attempts`, with the dirty diff taken out of the JSON into that row's column."""
    diff = None
    if provenance:
        provenance = dict(provenance)
        diff = provenance.pop(DIRTY_DIFF, None)
        row = db.execute("SELECT provenance FROM runs WHERE key = ?", (key,)).fetchone()
        former = json.loads(row[0]).get(FORMER_IDENTITIES) if row is not None else None
        run_provenance = {**provenance, FORMER_IDENTITIES: former} if former else provenance
    now = time.time()
    db.execute(
        """UPDATE runs SET status = 'running', attempts = attempts + 1,
               error = NULL, error_step = NULL, started_at = COALESCE(started_at, ?),
               node = COALESCE(?, node), provenance = COALESCE(?, provenance)
           WHERE key = ?""",
        (now, node, json.dumps(run_provenance, sort_keys=True) if provenance else None, key),
    )
    if provenance:
        db.execute(
            """INSERT INTO attempts (run_key, attempt, started_at, from_step, provenance, dirty_diff)
               SELECT key, COALESCE((SELECT MAX(attempt) FROM attempts WHERE run_key = ?), 0) + 1, ?,
                      progress_step, ?, ?
               FROM runs WHERE key = ?""",
            (key, now, json.dumps(provenance, sort_keys=True), diff, key),
        )


def _check_path(path: Path, *, create: bool) -> None:
    """Refuse, in one line, a path that cannot be a store: a folder, a device, a file of another format, a
    missing file (unless `create`, which makes the folder)."""
    where = str(path)
    if path.is_dir():
        raise UsageError(f"store path {where!r} is a directory; give a file such as results.db")
    if not path.exists():
        if not create:
            raise UsageError(f"no store at {where!r}; `viac-bench run` creates it")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UsageError(f"cannot create the store's folder {str(path.parent)!r}: {exc}") from exc
        return
    if not stat.S_ISREG(path.stat().st_mode):
        raise UsageError(
            f"store path {where!r} is not a regular file (a device?); give a file such as results.db"
        )
    try:
        with path.open("rb") as f:
            head = f.read(16)
    except OSError as exc:
        raise UsageError(f"cannot read the store {where!r}: {exc}") from exc
    if head not in (b"SQLite format 3\x00", b""):
        raise UsageError(f"{where!r} is not a SQLite store (refusing to touch it)")


def _read_only_reason(path: Path) -> str | None:
    """Why a writer could not write the store at `path` (None: it can): a read-only file system, file or
    folder (SQLite writes its `-wal` and `-shm` beside the store)."""
    folder = path.parent
    try:
        if os.statvfs(folder).f_flag & os.ST_RDONLY:
            return "its file system is mounted read-only"
    except OSError:
        return None
    if path.exists() and not os.access(path, os.W_OK):
        return "the file is read-only"
    if not os.access(folder, os.W_OK):
        return "its folder is read-only"
    return None


def _lock_writer(path: Path) -> int:
    """Take the one-writer lock: an exclusive `flock` on the store file itself (created empty if missing),
    so that every path to the same file meets it. Returns the descriptor that holds it."""
    why = _read_only_reason(path)
    if why is not None:
        raise UsageError(
            f"the store {str(path)!r} is read-only ({why}); `viac-bench run` writes it: give a writable "
            "--store (read commands work as they are; `viac-bench backup` copies it)"
        )
    try:
        fd = os.open(path, os.O_RDONLY | (0 if path.exists() else os.O_CREAT), 0o644)
    except OSError as exc:
        raise UsageError(f"cannot open the store {str(path)!r}: {exc}") from exc
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError as exc:
        holder = lock_holder(os.fstat(fd))
        os.close(fd)
        raise UsageError(
            f"another viac-bench run (pid {holder or '?'}) is using the store {str(path)!r}"
            " (one writer per store file, whatever path or link names it)"
        ) from exc
    return fd


def lock_holder(st: os.stat_result) -> int | None:
    """The pid that holds a `flock` on the file `st` describes (Linux' /proc/locks), or None."""
    try:
        lines = Path("/proc/locks").read_text().splitlines()
    except OSError:
        return None
    for line in lines:
        fields = line.split()
        if len(fields) < 6 or fields[1] != "FLOCK":  # "N: -> FLOCK ..." lines are waiters, not holders
            continue
        try:
            major, minor, inode = fields[5].split(":")
            if (int(major, 16), int(minor, 16), int(inode)) == (
                os.major(st.st_dev),
                os.minor(st.st_dev),
                st.st_ino,
            ):
                return int(fields[4])
        except ValueError:
            continue
    return None


def writer_active(path: str | Path) -> bool:
    """Whether a writer (a `viac-bench run`) holds the store at `path` now: read from /proc/locks, which
    takes no lock; elsewhere a shared `flock` is tried and released, so call it with no SQLite connection to
    the file open in this process (closing a descriptor of the file drops this process's POSIX locks)."""
    try:
        st = os.stat(path)
    except OSError:
        return False
    if Path("/proc/locks").exists():
        return lock_holder(st) is not None
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)
    return False


def file_uri(path: Path, query: str = "") -> str:
    """The SQLite URI of the file at `path`, which is always a path: this SQLite is built with URI names
    on (SQLITE_USE_URI), so a bare name starting with `file:` (`file:r.db?mode=memory`) would otherwise be
    read as a URI, opening another file than the one locked and checked, or none at all. The resolved
    path, percent-encoded (`?`, `#` and `%` in a name are the file's), names exactly that file."""
    uri = path.resolve().as_uri()
    return f"{uri}?{query}" if query else uri


def _connect_read_only(path: Path) -> sqlite3.Connection:
    """`mode=ro`: SQLite writes nothing (no journal, no -shm unless a writer made one). A WAL store in a
    folder this process cannot write, with no `-wal` beside it (a writer checkpointed it on close), cannot
    open its `-shm`: it is opened `immutable`, which is exact since no WAL holds anything more."""
    try:
        db = sqlite3.connect(file_uri(path, "mode=ro"), uri=True, isolation_level=None)
        db.execute("PRAGMA user_version").fetchone()
        return db
    except sqlite3.OperationalError as exc:
        wal = path.with_name(path.name + "-wal")
        if getattr(exc, "sqlite_errorname", "") != "SQLITE_CANTOPEN" or wal.exists():
            raise _fault(path, exc, 0.0) from exc
    except sqlite3.Error as exc:
        raise _fault(path, exc, 0.0) from exc
    try:
        return sqlite3.connect(file_uri(path, "immutable=1"), uri=True, isolation_level=None)
    except sqlite3.Error as exc:
        raise _fault(path, exc, 0.0) from exc


def _fault(path: Path, exc: sqlite3.Error, lock_timeout: float) -> FaultError:
    """SQLite's error as one line that names the store, says what happened to what is stored and how to
    go on."""
    where = str(path)
    name = getattr(exc, "sqlite_errorname", "") or ""
    msg = one_line(str(exc))
    if name.startswith("SQLITE_FULL") or "disk is full" in msg:
        return FaultError(
            f"the disk holding the store {where!r} is full ({msg}); what was stored before is intact: free "
            "space and rerun `viac-bench run` to resume"
        )
    if name.startswith(("SQLITE_BUSY", "SQLITE_LOCKED")) or "locked" in msg:
        return FaultError(
            f"the store {where!r} stayed locked by another process for {lock_timeout:g} s ({msg}: a sqlite3 "
            f"shell or another program holding a write transaction?); nothing stored was lost: end that "
            f"transaction and rerun to resume ({TIMEOUT_VAR} sets the wait)"
        )
    if name.startswith(("SQLITE_CORRUPT", "SQLITE_NOTADB")) or "malformed" in msg:
        return FaultError(
            f"the store {where!r} is damaged ({msg}); nothing more was written to it: restore it from a copy "
            f"(`viac-bench backup` makes one) or salvage it with `sqlite3 {where} .recover`"
        )
    if name.startswith("SQLITE_READONLY"):
        return FaultError(f"the store {where!r} cannot be written ({msg}); give a writable --store")
    if name.startswith("SQLITE_CANTOPEN"):
        return FaultError(f"cannot open the store {where!r} ({msg}): its folder or its -wal/-shm files?")
    return FaultError(f"the store {where!r}: {type(exc).__name__}: {msg}")


def _run_row(row: sqlite3.Row, where: str) -> RunRow:
    return RunRow(**check_run(where, dict(row)))  # checked: a damaged row is one DamagedRow line
