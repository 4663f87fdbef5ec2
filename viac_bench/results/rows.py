"""Rows as stored: how a record is written into one (`evaluation_row`, `metrics_row`), what a reader
checks of one before it trusts it (`check_run`, `check_evaluation`, ...), and the rows as read (`RunRow`,
`Attempt`).

SQLite keeps what it is given: a column declared INTEGER holds a text `'abc'`, a JSON column holds any text.
The store writes only well-formed rows, but a store is a file, and a file gets edited by hand, damaged by a
disk or written by another program. Every reader (`status`, `results`, `leaderboard`, and `run` planning)
reads rows through the checks, so a damaged row is one `DamagedRow` line naming the store, the run key,
the column and what is wrong, never a traceback deep in the code that used the value.
"""

from __future__ import annotations

import json
import math
import numbers
import reprlib
import sqlite3
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from viac_bench.contracts.errors import FaultError

#: Evaluations a budget may schedule; far above any real budget (the paper's 3M steps every 5000: 600), low
#: enough that a schedule is never a list too large to build (a budget edited to steps=1e18 would be).
MAX_EVALUATIONS = 1_000_000


class DamagedRow(FaultError):
    """A stored row whose value cannot be what viac-bench wrote (exit 1: the file's fault)."""

    def __init__(self, store: str, key: object, column: str, what: str) -> None:
        super().__init__(
            f"the store {store!r}: run {str(key)[:80]!r}: {column} {what}; the row was damaged or edited: "
            f"fix or delete it (`sqlite3 {store}`), or restore the store from a copy"
        )
        self.key = key


def _is_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_number(x: object) -> bool:
    """A real number as JSON or SQLite gives one (NaN and infinities included: what a run computed is not
    for a reader to judge, only whether it is a number)."""
    return isinstance(x, int | float) and not isinstance(x, bool)


def _shown(x: object) -> str:
    text = repr(x)
    return text if len(text) <= 40 else text[:37] + "..."


class _Checker:
    def __init__(self, store: str, key: object) -> None:
        self.store, self.key = store, key

    def fail(self, column: str, what: str) -> DamagedRow:
        return DamagedRow(self.store, self.key, column, what)

    def text(self, d: Mapping[str, Any], column: str, *, optional: bool = False) -> None:
        v = d[column]
        if not (isinstance(v, str) and (v or optional)) and not (optional and v is None):
            raise self.fail(column, f"is {_shown(v)}, not a non-empty text")

    def integer(
        self, d: Mapping[str, Any], column: str, *, least: int | None = None, optional: bool = False
    ) -> None:
        v = d[column]
        if optional and v is None:
            return
        if not _is_int(v):
            raise self.fail(column, f"is {_shown(v)}, not an integer")
        if least is not None and v < least:
            raise self.fail(column, f"is {v}, below its least value {least}")

    def number(self, d: Mapping[str, Any], column: str, *, optional: bool = False) -> None:
        v = d[column]
        if optional and v is None:
            return
        if not _is_number(v):
            raise self.fail(column, f"is {_shown(v)}, not a number")

    def json(self, d: Mapping[str, Any], column: str, *, optional: bool = False) -> Any:
        raw = d[column]
        if raw is None and optional:
            return None
        if not isinstance(raw, str):
            raise self.fail(column, f"is {_shown(raw)}, not JSON text")
        try:
            return json.loads(raw)
        except (ValueError, RecursionError):
            raise self.fail(column, f"is not valid JSON ({_shown(raw)})") from None


def check_budget(store: str, key: object, raw: object) -> dict[str, Any]:
    """A run's `budget` column: a JSON object whose steps, eval_every and eval_episodes (where present) are
    integers >= 1, with at most `MAX_EVALUATIONS` evaluations."""
    check = _Checker(store, key)
    value = check.json({"budget": raw}, "budget")
    if not isinstance(value, dict):
        raise check.fail("budget", f"is {_shown(value)}, not a JSON object")
    for field in ("steps", "eval_every", "eval_episodes"):
        v = value.get(field)
        if (field == "steps" or v is not None) and not (isinstance(v, int) and _is_int(v) and v >= 1):
            raise check.fail("budget", f"has {field} = {_shown(v)}, not an integer >= 1")
    ls = value.get("learning_starts")
    if ls is not None and (not _is_int(ls) or ls < 0):
        raise check.fail("budget", f"has learning_starts = {_shown(ls)}, not an integer >= 0")
    every = value.get("eval_every")
    if every is not None and value["steps"] // every > MAX_EVALUATIONS:
        raise check.fail(
            "budget",
            f"schedules {value['steps'] // every:,} evaluations (steps {value['steps']:,}, eval_every "
            f"{every:,}); at most {MAX_EVALUATIONS:,}",
        )
    return value


def check_object(store: str, key: object, column: str, raw: object) -> dict[str, Any]:
    """A JSON-object column (`config`, `provenance`) of run `key`."""
    check = _Checker(store, key)
    value = check.json({column: raw}, column)
    if not isinstance(value, dict):
        raise check.fail(column, f"is {_shown(value)}, not a JSON object")
    return value


def check_run(store: str, d: dict[str, Any]) -> dict[str, Any]:
    """A `runs` row as a dict of checked values, its JSON columns decoded."""
    check = _Checker(store, d.get("key"))
    check.text(d, "key")
    for column in ("suite", "task_id", "agent", "status"):
        check.text(d, column)
    for column in ("task_version", "seed"):
        check.integer(d, column)
    check.integer(d, "steps", least=1)
    check.integer(d, "progress_step", least=0)
    check.integer(d, "attempts", least=0)
    check.integer(d, "error_step", optional=True)
    check.text(d, "error", optional=True)
    check.text(d, "node", optional=True)
    check.number(d, "created_at")
    check.number(d, "wall_s")
    for column in ("started_at", "finished_at"):
        check.number(d, column, optional=True)
    out = dict(d)
    for column in ("config", "provenance"):
        out[column] = check_object(store, d["key"], column, d[column])
    out["budget"] = check_budget(store, d["key"], d["budget"])
    return out


def check_evaluation(store: str, d: dict[str, Any]) -> dict[str, Any]:
    """An `evaluations` row (joined with its run) as a dict of checked values, its JSON columns decoded:
    per-episode `returns` (numbers, at least one), `lengths` (integers >= 0) and `successes` (bools,
    or NULL) of one length; `agent_returns` NULL or one list of numbers per episode; `policy` NULL
    or an object."""
    check = _Checker(store, d.get("run_key"))
    for column in ("suite", "task", "agent"):  # the run's columns a reader prints beside the evaluation
        check.text(d, column)
    check.integer(d, "seed")
    check.integer(d, "step", least=0)
    check.integer(d, "updates", least=0)
    for column in ("wall_s", "return_mean", "return_std"):
        check.number(d, column)
    for column in ("success_rate", "q_bias"):
        check.number(d, column, optional=True)
    out = dict(d)
    returns = check.json(d, "returns")
    if not (isinstance(returns, list) and returns and all(_is_number(r) for r in returns)):
        raise check.fail("returns", f"at step {d['step']} is {_shown(returns)}, not a list of numbers")
    episodes = len(returns)
    lengths = check.json(d, "lengths")
    if not (
        isinstance(lengths, list) and len(lengths) == episodes and all(_is_int(n) and n >= 0 for n in lengths)
    ):
        raise check.fail("lengths", f"at step {d['step']} is {_shown(lengths)}, not {episodes} integers >= 0")
    successes = check.json(d, "successes", optional=True)
    if successes is not None and not (
        isinstance(successes, list)
        and len(successes) == episodes
        and all(isinstance(s, bool) for s in successes)
    ):
        raise check.fail("successes", f"at step {d['step']} is {_shown(successes)}, not {episodes} booleans")
    policy = check.json(d, "policy", optional=True)
    if policy is not None and not isinstance(policy, dict):
        raise check.fail("policy", f"at step {d['step']} is {_shown(policy)}, not a JSON object")
    agent_returns = check.json(d, "agent_returns", optional=True)
    if agent_returns is not None and not (
        isinstance(agent_returns, list)
        and len(agent_returns) == episodes
        and all(isinstance(a, list) and a and all(_is_number(r) for r in a) for a in agent_returns)
    ):
        raise check.fail(
            "agent_returns",
            f"at step {d['step']} is {_shown(agent_returns)}, not {episodes} lists of returns",
        )
    out.update(
        returns=returns, lengths=lengths, successes=successes, policy=policy, agent_returns=agent_returns
    )
    return out


def check_metrics(store: str, key: object, step: object, raw: object) -> tuple[int, dict[str, float | None]]:
    """A `train_metrics` row: an integer step and a JSON object of numbers (or null)."""
    check = _Checker(store, key)
    d = {"step": step, "metrics": raw}
    check.integer(d, "step", least=0)
    value = check.json(d, "metrics")
    if not (isinstance(value, dict) and all(v is None or _is_number(v) for v in value.values())):
        raise check.fail("metrics", f"at step {step} is {_shown(value)}, not an object of numbers")
    assert isinstance(step, int)  # checked above
    return step, value


def check_attempt(store: str, d: dict[str, Any]) -> dict[str, Any]:
    """An `attempts` row as a dict of checked values, its provenance decoded: an integer attempt >= 1, a
    start time and a start step where known (NULL for an attempt recorded by the migration to schema 4), a
    provenance object, and the dirty diff as text or NULL."""
    check = _Checker(store, d.get("run_key"))
    check.integer(d, "attempt", least=1)
    check.number(d, "started_at", optional=True)
    check.integer(d, "from_step", least=0, optional=True)
    if "dirty_diff" in d:
        check.text(d, "dirty_diff", optional=True)
    out = dict(d)
    out["provenance"] = check_object(store, d["run_key"], "provenance", d["provenance"])
    return out


# --- the rows as read ---------------------------------------------------------------------------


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
    """Seconds since the epoch; None for an attempt the migration to schema 4 recorded (not known)."""
    from_step: int | None
    """The env step it started from (0: from scratch); None where that migration recorded it."""
    provenance: dict[str, Any]
    """What `viac_bench.run.provenance.provenance` recorded for it (`"recorded": "migrated"` where that
    migration kept it: the last attempt of a run stored before attempts had rows)."""
    dirty_diff: str | None = None
    """The checkout's local changes (`git diff HEAD`), where it had any and they were asked for."""


def run_row(row: sqlite3.Row, where: str) -> RunRow:
    return RunRow(**check_run(where, dict(row)))  # checked: a damaged row is one DamagedRow line


# --- writing: a record as its row -------------------------------------------------------------------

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

INSERT_EVALUATION = """INSERT OR REPLACE INTO evaluations
    (run_key, step, updates, wall_s, returns, lengths, successes, return_mean, return_std, success_rate,
     q_bias, policy, agent_returns) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)"""
INSERT_METRICS = "INSERT OR REPLACE INTO train_metrics (run_key, step, metrics) VALUES (?, ?, ?)"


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


def _finite_or_none(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)
