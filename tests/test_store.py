"""The SQLite store: its schema version (a store of any other refused, untouched), idempotent evaluations,
refusal of bad paths."""

from __future__ import annotations

import hashlib
import sqlite3
from pathlib import Path

import pytest
from run_helpers import declare_run

from viac_bench.contracts.errors import UsageError
from viac_bench.results.store import DIRTY_DIFF, SCHEMA_VERSION, Store
from viac_bench.run.events import EvalRecord, evaluation_fields
from viac_bench.run.provenance import diff_hash


def _evaluate(store: Store, key: str, step: int, ret: float) -> None:
    store.add_evaluation(key, step=step, updates=step, wall_s=1.0, returns=[ret, ret + 2], lengths=[200, 200])


# A current store taken back to each older schema: without the tables and columns the later ones added.
_BACK_TO = {
    3: "DROP TABLE attempts; PRAGMA user_version=3;",
    2: "DROP TABLE attempts; ALTER TABLE evaluations DROP COLUMN agent_returns; PRAGMA user_version=2;",
    1: (
        "DROP TABLE attempts; ALTER TABLE evaluations DROP COLUMN agent_returns; "
        "ALTER TABLE evaluations DROP COLUMN policy; PRAGMA user_version=1;"
    ),
}


def test_new_store_is_wal_sqlite_at_the_current_schema(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "results.db"
    with Store(path) as store:
        assert store.schema_version == SCHEMA_VERSION
        assert store.integrity_check() == "ok"
    db = sqlite3.connect(path)
    assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")} >= {
        "runs",
        "evaluations",
        "train_metrics",
    }


def test_evaluations_are_replaced_never_duplicated(tmp_path: Path) -> None:
    with Store(tmp_path / "r.db") as store:
        declare_run(store, "k1")
        _evaluate(store, "k1", 1000, -500.0)
        _evaluate(store, "k1", 2000, -300.0)
        _evaluate(store, "k1", 2000, -250.0)  # the resumed run redoes step 2000
        rows = store.evaluations("k1")
        assert [r["step"] for r in rows] == [1000, 2000]
        assert rows[1]["return_mean"] == -249.0 and rows[1]["return_std"] == 1.0
        assert (
            rows[1]["task"] == "classic/Pendulum-v1"
            and rows[1]["agent"] == "td3"
            and rows[1]["episodes"] == 2
        )


def test_truncate_after_drops_only_later_records(tmp_path: Path) -> None:
    with Store(tmp_path / "r.db") as store:
        declare_run(store, "k1")
        for step in (1000, 2000, 3000):
            _evaluate(store, "k1", step, float(step))
            store.add_train_metrics("k1", step, {"critic_loss": 1.0, "alpha": float("nan")})
        assert store.truncate_after("k1", 2000) == 1
        assert [r["step"] for r in store.evaluations("k1")] == [1000, 2000]
        assert [s for s, _ in store.train_metrics("k1")] == [1000, 2000]
        assert store.train_metrics("k1")[0][1] == {"alpha": None, "critic_loss": 1.0}  # NaN stored as null


def test_run_lifecycle_and_upsert_keeps_history(tmp_path: Path) -> None:
    with Store(tmp_path / "r.db") as store:
        declare_run(store, "k1")
        store.mark_running("k1", node="host-a")
        _evaluate(store, "k1", 1000, 1.0)
        store.finish_run("k1", "failed", error="PhysicsError: bad", error_step=1500)
        declare_run(store, "k1")  # planning the same run again changes nothing stored
        run = store.run("k1")
        assert run is not None and run.status == "failed" and run.error_step == 1500 and run.attempts == 1
        assert run.provenance["packages"]["viac-bench"]
        assert len(store.evaluations("k1")) == 1
        store.reset_run("k1")
        assert store.run("k1").status == "pending" and store.evaluations("k1") == []
        with pytest.raises(ValueError, match="unknown status 'done'"):
            store.finish_run("k1", "done")


def test_a_newer_schema_is_refused_and_left_untouched(tmp_path: Path) -> None:
    path = tmp_path / "r.db"
    Store(path).close()
    db = sqlite3.connect(path)
    db.execute(f"PRAGMA user_version={SCHEMA_VERSION + 1}")
    db.close()
    before = hashlib.sha256(path.read_bytes()).hexdigest()
    with pytest.raises(UsageError, match=f"schema version {SCHEMA_VERSION + 1}, newer than"):
        Store(path)
    assert hashlib.sha256(path.read_bytes()).hexdigest() == before


def test_an_empty_file_becomes_a_store_at_the_current_schema(tmp_path: Path) -> None:
    path = tmp_path / "r.db"
    sqlite3.connect(path).execute("PRAGMA user_version=0").connection.close()  # an empty, version-0 file
    with Store(path) as store:
        assert store.schema_version == SCHEMA_VERSION
        declare_run(store, "k1")
        _evaluate(store, "k1", 1000, 1.0)
        assert [r["step"] for r in store.evaluations("k1")] == [1000]


@pytest.mark.parametrize("version", sorted(_BACK_TO))
def test_a_store_of_an_older_schema_is_refused_in_one_line_and_left_untouched(
    tmp_path: Path, version: int, capsys: pytest.CaptureFixture[str]
) -> None:
    """Stores older than the current schema are not migrated any more (every store of this repository is at
    it): a writer, a reader and `viac-bench status` each refuse one in one line naming its version, and the
    file stays as it was, its evaluations and its schema version included."""
    from viac_bench.cli import main as cli_module

    path = tmp_path / "r.db"
    with Store(path) as store:
        declare_run(store, "k1")
        _evaluate(store, "k1", 1000, 1.0)
    db = sqlite3.connect(path)
    db.executescript(_BACK_TO[version])
    db.close()
    before = hashlib.sha256(path.read_bytes()).hexdigest()
    needle = f"has schema version {version}, older than the {SCHEMA_VERSION} this viac-bench reads"
    for read_only in (False, True):
        with pytest.raises(UsageError, match=needle) as err:
            Store(path, read_only=read_only)
        assert "\n" not in str(err.value) and "nothing was changed" in str(err.value)
    assert cli_module.main(["status", "--store", str(path)]) == 2
    out = capsys.readouterr()
    assert needle in out.err and len(out.err.strip().splitlines()) == 1 and not out.out, out
    assert hashlib.sha256(path.read_bytes()).hexdigest() == before
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    assert db.execute("PRAGMA user_version").fetchone()[0] == version
    assert db.execute("SELECT step FROM evaluations").fetchall() == [(1000,)]
    db.close()


def test_a_file_that_is_not_sqlite_is_refused_and_left_untouched(tmp_path: Path) -> None:
    path = tmp_path / "notes.txt"
    path.write_text("my precious notes\n")
    with pytest.raises(UsageError, match="is not a SQLite store"):
        Store(path)
    assert path.read_text() == "my precious notes\n"


def test_directory_and_unwritable_paths_are_usage_errors(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="is a directory"):
        Store(tmp_path)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(UsageError, match="cannot create the store's folder"):
        Store(blocker / "results.db")
    with pytest.raises(UsageError, match="no store at"):
        Store(tmp_path / "missing.db", create=False)


@pytest.mark.slow
def test_results_and_status_commands_read_the_store(tmp_path: Path) -> None:
    import csv
    import io
    import json

    from conftest import cli

    path = tmp_path / "r.db"
    with Store(path) as store:
        declare_run(store, "k1", seed=0)
        declare_run(store, "k2", seed=1)
        _evaluate(store, "k1", 1000, -500.0)
        _evaluate(store, "k1", 2000, -300.0)
        store.set_progress("k1", 2000, 12.5)
        store.finish_run("k1", "completed")
        store.finish_run("k2", "failed", error="FloatingPointError: critic loss is nan", error_step=700)

    proc = cli("results", "--store", str(path))
    assert proc.returncode == 0, proc.stderr
    rows = list(csv.DictReader(io.StringIO(proc.stdout)))
    assert [(r["seed"], r["step"], r["return_mean"]) for r in rows] == [
        ("0", "1000", "-499.0"),
        ("0", "2000", "-299.0"),
    ]
    for column in (
        "run_key",
        "suite",
        "task",
        "agent",
        "return_std",
        "success_rate",
        "q_bias",
        "updates",
        "wall_s",
    ):
        assert column in rows[0]
    as_json = json.loads(cli("results", "--store", str(path), "--format", "json").stdout)
    assert as_json[1]["return_mean"] == -299.0 and as_json[1]["success_rate"] is None

    status = json.loads(cli("status", "--store", str(path), "--format", "json").stdout)
    assert status["counts"]["completed"] == 1 and status["counts"]["failed"] == 1
    table = cli("status", "--store", str(path)).stdout
    assert "2 runs: 0 pending, 0 running, 1 completed, 1 failed, 0 interrupted" in table
    assert "step 700: FloatingPointError: critic loss is nan" in table


def test_results_on_a_missing_store_is_one_line(tmp_path: Path) -> None:
    from conftest import cli

    proc = cli("results", "--store", str(tmp_path / "nope.db"))
    assert proc.returncode == 2 and "no store at" in proc.stderr and len(proc.stderr.splitlines()) == 1
    assert not (tmp_path / "nope.db").exists()


def test_per_agent_returns_round_trip_beside_the_team_return(tmp_path: Path) -> None:
    """A multi-agent evaluation stores each agent's return per episode, in plain floats whatever the record
    held (numpy's included); a single-agent one stores None."""
    import numpy as np

    team = EvalRecord(
        1000, 1000, [3.0, 5.0], [100, 100], None, 0.0, 1.0, agent_returns=[[np.float32(1.0), 2.0], [2.5, 2.5]]
    )
    single = EvalRecord(2000, 2000, [4.0, 6.0], [100, 100], None, 0.0, 2.0)
    fields = evaluation_fields(team, 1.0)
    assert fields["agent_returns"] == [[1.0, 2.0], [2.5, 2.5]]
    assert all(type(r) is float for episode in fields["agent_returns"] for r in episode)
    assert evaluation_fields(single, 2.0)["agent_returns"] is None
    with Store(tmp_path / "r.db") as store:
        declare_run(store, "k1")
        store.add_evaluation("k1", **fields)
        store.add_evaluation("k1", **evaluation_fields(single, 2.0))
        rows = store.evaluations("k1")
    assert [r["agent_returns"] for r in rows] == [[[1.0, 2.0], [2.5, 2.5]], None]
    assert [r["return_mean"] for r in rows] == [4.0, 5.0]  # the team's returns, as before


@pytest.mark.parametrize(
    ("agent_returns", "needle"),
    [
        ([[1.0, 2.0]], r"one list of agent returns per episode \(2\), got \[\[1.0, 2.0\]\]"),
        ("1.0", r"per episode \(2\), got '1.0'"),
        (
            [[1.0, 2.0], [3.0]],
            r"agent_returns\[1\] holds the returns of 1 agent\(s\), agent_returns\[0\] of 2: \[3.0\]",
        ),
        ([[], []], r"agent_returns\[0\] must be a list of one return per agent, got \[\]"),
        ([[1.0, float("nan")], [1.0, 2.0]], r"agent_returns\[0\]\[1\] must be a finite number, got nan"),
        ([[1.0, 2.0], [1.0, "2"]], r"agent_returns\[1\]\[1\] must be a finite number, got '2'"),
    ],
)
def test_malformed_agent_returns_are_refused_in_one_line(
    tmp_path: Path, agent_returns: object, needle: str
) -> None:
    with Store(tmp_path / "r.db") as store:
        declare_run(store, "k1")
        with pytest.raises(ValueError, match=needle) as err:
            store.add_evaluation(
                "k1",
                step=1000,
                updates=1,
                wall_s=1.0,
                returns=[3.0, 3.0],
                lengths=[1, 1],
                agent_returns=agent_returns,
            )
        assert len(str(err.value).splitlines()) == 1
        assert store.evaluations("k1") == []


def test_results_command_exports_per_agent_returns(tmp_path: Path) -> None:
    import csv
    import io
    import json

    from conftest import cli

    path = tmp_path / "r.db"
    with Store(path) as store:
        declare_run(store, "k1")
        store.add_evaluation(
            "k1",
            step=1000,
            updates=1000,
            wall_s=1.0,
            returns=[3.0],
            lengths=[50],
            agent_returns=[[-1.0, 4.0]],
        )
        _evaluate(store, "k1", 2000, 1.0)  # a single-agent row
    proc = cli("results", "--store", str(path))
    assert proc.returncode == 0, proc.stderr
    rows = list(csv.DictReader(io.StringIO(proc.stdout)))
    assert [json.loads(r["agent_returns"]) if r["agent_returns"] else None for r in rows] == [
        [[-1.0, 4.0]],
        None,
    ]
    assert rows[1]["agent_returns"] == ""
    proc = cli("results", "--store", str(path), "--format", "json")
    assert proc.returncode == 0, proc.stderr
    assert [r["agent_returns"] for r in json.loads(proc.stdout)] == [[[-1.0, 4.0]], None]


# --- attempts: each keeps its own provenance ---------------------------------------------------------


def _provenance(commit: str, host: str, diff: str | None = None) -> dict:
    out = {"git_commit": commit, "host_id": host, "git_dirty_diff_sha256": diff and diff_hash(diff)}
    return {**out, DIRTY_DIFF: diff} if diff is not None else out


def test_each_attempt_of_a_run_keeps_its_commit_host_and_dirty_diff(tmp_path: Path) -> None:
    """A run started on one machine and resumed on another from a checkout with local changes: both
    attempts' provenance stays, each with the env step it started from; the run's own provenance is its
    last attempt's; the diff is kept in the attempt's row (read when asked for), its hash in the JSON."""
    diff = "--- a/x.py\n+++ b/x.py\n@@ -1 +1 @@\n-a = 1\n+a = 2\n"
    with Store(tmp_path / "r.db") as store:
        declare_run(store, "k1")
        declare_run(store, "k2", seed=1)
        store.resume_run("k1", 0, provenance=_provenance("abc", "CPU A #111"))
        _evaluate(store, "k1", 1000, 1.0)
        store.resume_run("k1", 1000, wall_s=5.0, provenance=_provenance("def+dirty", "CPU B #222", diff))
        first, second = store.attempts(["k1"])["k1"]
        assert (first.attempt, first.from_step, first.provenance["git_commit"]) == (1, 0, "abc")
        assert (second.attempt, second.from_step, second.provenance["host_id"]) == (2, 1000, "CPU B #222")
        assert second.dirty_diff is None and DIRTY_DIFF not in second.provenance  # not read unless asked
        assert second.provenance["git_dirty_diff_sha256"] == diff_hash(diff)
        assert store.attempts(["k1"], diffs=True)["k1"][1].dirty_diff == diff
        assert store.attempts(diffs=True)["k1"][0].dirty_diff is None
        assert first.started_at is not None and second.started_at is not None
        assert first.started_at <= second.started_at
        row = store.run("k1")
        assert row is not None and row.attempts == 2 and DIRTY_DIFF not in row.provenance
        assert row.provenance == second.provenance
        assert "k2" not in store.attempts()  # never started: no attempt
