"""The results store: one embedded SQLite file (WAL mode) with a versioned schema; `Store` is its handle.

Only the driver process writes (workers, local or Ray, send records back). The store's parts, each a module
of its own job:

- `viac_bench.results.schema`: the tables (`runs`, `evaluations`, `train_metrics`, `attempts`), the schema
  version, and the check that refuses a file of another version or another program;
- `viac_bench.results.files`: the path checks, the one-writer lock, opening the file read-only, and
  SQLite's errors as one line;
- `viac_bench.results.rows`: a record as its row, and the checks a reader makes of a stored row;
- `viac_bench.results.coverage`: the evaluations a budget schedules and those a run holds.

`evaluations()` joins each evaluation with its run, including the run's HER spec (`her` in its config,
None when off); `attempts()` reads each run's attempts, with their provenance.

Safety rules (each tested in tests/test_store.py and tests/test_reliability.py):
- One writer: a writing `Store` holds an exclusive `flock` on the store file itself, so every path to it (a
  symlink, a hard link, a bind mount) meets the same lock; a second writer is refused in one line. The lock
  is taken before SQLite opens the file and released after SQLite closed it (closing any other descriptor of
  the file would drop SQLite's own POSIX locks).
- Readers never write: `Store(path, read_only=True)` opens `file:...?mode=ro` (no journal, no schema, no
  journal-mode switch; beside a WAL store SQLite may create the empty `-wal`/`-shm` any reader needs); a WAL
  store in a read-only folder whose WAL was checkpointed is read `immutable`.
- A file that is not a store of this schema (another program's SQLite database, a device, a store of a
  newer, an older or a negative schema version) is refused in one line naming what it is, untouched.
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
import json
import os
import sqlite3
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from viac_bench.contracts.errors import FaultError, UsageError, one_line
from viac_bench.results import schema
from viac_bench.results.coverage import Coverage, coverage_of, evaluation_steps
from viac_bench.results.files import (
    LOCK_TIMEOUT,
    TIMEOUT_VAR,
    check_path,
    connect_read_only,
    fault,
    file_uri,
    lock_holder,
    lock_writer,
    store_timeout,
    writer_active,
)
from viac_bench.results.rows import (
    INSERT_EVALUATION,
    INSERT_METRICS,
    RESULT_COLUMNS,
    Attempt,
    DamagedRow,
    RunRow,
    check_attempt,
    check_budget,
    check_evaluation,
    check_metrics,
    check_object,
    evaluation_row,
    metrics_row,
    run_row,
)
from viac_bench.results.schema import (
    SCHEMA_VERSION,
    STATUSES,
    TIMING_COLUMNS,
    TIMING_METRICS,
    contents_without_timings,
)

# The names callers have always imported from here, whichever module of the store holds them now.
__all__ = [
    "DEFAULT_STORE",
    "DIRTY_DIFF",
    "FORMER_IDENTITIES",
    "LOCK_TIMEOUT",
    "RESULT_COLUMNS",
    "SCHEMA_VERSION",
    "STATUSES",
    "TIMEOUT_VAR",
    "TIMING_COLUMNS",
    "TIMING_METRICS",
    "Attempt",
    "Coverage",
    "RunIdentity",
    "RunRow",
    "Store",
    "contents_without_timings",
    "evaluation_row",
    "evaluation_steps",
    "file_uri",
    "lock_holder",
    "metrics_row",
    "store_timeout",
    "writer_active",
]

DEFAULT_STORE = Path("viac-results") / "results.db"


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
        check_path(self.path, create=create and not read_only)
        if read_only:
            self._db = connect_read_only(self.path)
        else:
            self._lock_fd = lock_writer(self.path)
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
                version = schema.check_version(self._db, str(self.path), read_only=read_only)
                if not read_only:
                    self._db.execute("PRAGMA journal_mode=WAL")
                    self._db.execute("PRAGMA synchronous=NORMAL")
                self._db.execute("PRAGMA foreign_keys=ON")
                if version == 0:  # an empty file (a writer's: a reader refuses it): the tables are made
                    with self.transaction():
                        schema.create(self._db)
        except BaseException:
            self.close(checkpoint=False)
            raise

    # --- the connection ----------------------------------------------------------------------------
    @property
    def schema_version(self) -> int:
        with self._guard():
            return int(self._db.execute("PRAGMA user_version").fetchone()[0])

    @contextmanager
    def _guard(self) -> Iterator[None]:
        """SQLite's errors as one-line `FaultError`s naming the store (`viac_bench.results.files.fault`)."""
        try:
            yield
        except sqlite3.Error as exc:
            raise fault(self.path, exc, self.lock_timeout) from exc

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
                    raise fault(self.path, exc, self.lock_timeout) from exc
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
            os.close(self._lock_fd)  # after SQLite closed the file: see `viac_bench.results.files`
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
        return run_row(row, str(self.path)) if row else None

    def runs(self, *, suite: str | None = None, status: str | None = None) -> list[RunRow]:
        sql, args = "SELECT * FROM runs WHERE 1=1", list[str]()
        if suite is not None:
            sql, args = sql + " AND suite = ?", [*args, suite]
        if status is not None:
            sql, args = sql + " AND status = ?", [*args, status]
        with self._guard():
            rows = self._db.execute(sql + " ORDER BY suite, task_id, agent, seed", args).fetchall()
        return [run_row(r, str(self.path)) for r in rows]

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
            key: coverage_of(check_budget(where, key, b), stored.get(key, set()))
            for key, b in budgets.items()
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
            db.execute(INSERT_EVALUATION, row)

    def add_train_metrics(self, run_key: str, step: int, metrics: Mapping[str, float]) -> None:
        with self.transaction() as db:
            db.execute(INSERT_METRICS, metrics_row(run_key, step, metrics))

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
                db.execute(INSERT_EVALUATION, evaluation_row(key, e))
            for s, metrics in train_metrics:
                db.execute(INSERT_METRICS, metrics_row(key, s, metrics))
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
