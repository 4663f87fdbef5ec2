"""Damaged rows: a store edited by hand or by a disk. Every reader checks what it reads: `status`,
`results` and `leaderboard` end in one line naming the run key, the column and what is wrong (exit 1) and
change nothing; `run` sets the damaged run aside and runs the rest of its plan."""

from __future__ import annotations

import hashlib
import json
import sqlite3
from pathlib import Path

import pytest
from conftest import cli
from hypothesis import given
from hypothesis import strategies as st
from run_helpers import declare_run, fuzz_settings

from viac_bench.cli import main as cli_module
from viac_bench.results.store import Store

READERS = (
    ["status"],
    ["status", "--format", "json"],
    ["results"],
    ["results", "--format", "json"],
    ["leaderboard"],
    ["leaderboard", "--format", "json"],
)


def _store(path: Path, seeds: int = 2) -> Path:
    """A small real store: `seeds` completed Pendulum td3 runs, one attempt each, with evaluations at 1000
    and 2000 and one record of training metrics each."""
    with Store(path) as store:
        for seed in range(seeds):
            key = f"k{seed}"
            declare_run(store, key, seed=seed)
            store.mark_running(key, provenance={"git_commit": "abc", "host_id": "CPU #0", "seeds_batched": 1})
            for step in (1000, 2000):
                store.add_evaluation(
                    key,
                    step=step,
                    updates=step,
                    wall_s=1.0,
                    returns=[-500.0 + seed, -400.0],
                    lengths=[200, 200],
                )
            store.add_train_metrics(key, 1000, {"critic_loss": 0.5})
            store.finish_run(key, "completed")
    return path


def _damage(path: Path, sql: str) -> None:
    db = sqlite3.connect(path)
    db.execute(sql)
    db.commit()
    db.close()


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


ALL = frozenset({"status", "results", "leaderboard"})
#: (damage, what the line says, the readers that read the damaged value: `status` reads runs and which
#: evaluation steps are stored; `results` evaluations and the run columns it prints, not budgets; none reads
#: training metrics, which `run` checks through `Store.damaged`)
DAMAGES = [
    ("UPDATE runs SET config = 'not json{' WHERE key = 'k1'", "run 'k1': config is not valid JSON", ALL),
    (
        "UPDATE runs SET config = '[1, 2]' WHERE key = 'k1'",
        "run 'k1': config is [1, 2], not a JSON object",
        ALL,
    ),
    (
        """UPDATE runs SET budget = '{"steps": 2000, "eval_every": 0}' WHERE key = 'k1'""",
        "run 'k1': budget has eval_every = 0, not an integer >= 1",
        ALL - {"results"},
    ),
    (
        """UPDATE runs SET budget = '{"steps": 1000000000000000000, "eval_every": 1000}' WHERE key = 'k1'""",
        "run 'k1': budget schedules 1,000,000,000,000,000 evaluations",
        ALL - {"results"},
    ),
    ("UPDATE runs SET seed = 'one' WHERE key = 'k1'", "run 'k1': seed is 'one', not an integer", ALL),
    (
        """UPDATE evaluations SET returns = '"x"' WHERE run_key = 'k1' AND step = 1000""",
        "run 'k1': returns at step 1000 is 'x', not a list of numbers",
        ALL - {"status"},
    ),
    (
        "UPDATE evaluations SET step = 'abc' WHERE run_key = 'k1' AND step = 2000",
        "run 'k1': step is 'abc', not an integer",
        ALL,
    ),
    (
        "UPDATE evaluations SET lengths = '[200]' WHERE run_key = 'k1' AND step = 1000",
        "run 'k1': lengths at step 1000 is [200], not 2 integers >= 0",
        ALL - {"status"},
    ),
    (
        "UPDATE attempts SET provenance = '[]' WHERE run_key = 'k1'",
        "run 'k1': provenance is [], not a JSON object",
        frozenset({"leaderboard"}),  # which commits and hosts made the board
    ),
    (
        "UPDATE train_metrics SET metrics = 'nope' WHERE run_key = 'k1'",
        "run 'k1': metrics is not valid JSON",
        frozenset(),
    ),
]


@pytest.mark.parametrize(("sql", "needle", "readers"), DAMAGES)
def test_a_damaged_row_is_one_line_naming_it_for_every_reader_and_changes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], sql: str, needle: str, readers: frozenset[str]
) -> None:
    path = _store(tmp_path / "r.db")
    _damage(path, sql)
    before = _digest(path)
    for command in READERS:
        code = cli_module.main([*command, "--store", str(path)])
        err = capsys.readouterr().err
        if command[0] not in readers:  # it does not read the damaged value
            assert code == 0, (command, err)
            continue
        assert code == 1, (command, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0] and "Traceback" not in err, (command, err)
        assert _digest(path) == before, command


def test_store_damaged_names_each_damaged_run_with_its_line(tmp_path: Path) -> None:
    path = _store(tmp_path / "r.db")
    _damage(path, "UPDATE train_metrics SET metrics = '[1]' WHERE run_key = 'k0'")
    with Store(path, read_only=True) as store:
        assert store.damaged(["k0", "k1", "absent"]) == {
            "k0": f"the store {str(path)!r}: run 'k0': metrics at step 1000 is [1], not an object of "
            f"numbers; the row was damaged or edited: fix or delete it (`sqlite3 {path}`), or restore the "
            "store from a copy"
        }


TINY = ["run", "--suite", "classic", "--tasks", "Pendulum", "--agents", "td3:hidden=16x16,batch_size=16"]
TINY += ["--seeds", "2", "--steps", "300", "--eval-every", "150", "--eval-episodes", "1"]
TINY += ["--learning-starts", "100", "--no-probe", "--workers", "1", "--vectorize-seeds", "1"]


@pytest.mark.slow
def test_run_sets_a_damaged_run_aside_and_runs_the_rest(tmp_path: Path) -> None:
    store = tmp_path / "r.db"
    assert cli(*TINY, "--seeds", "1", "--store", str(store)).returncode == 0  # seed 0 completes
    db = sqlite3.connect(store)
    ((key0,),) = db.execute("SELECT key FROM runs WHERE seed = 0").fetchall()
    db.execute("UPDATE evaluations SET returns = 'oops' WHERE run_key = ? AND step = 150", (key0,))
    db.commit()
    damaged = db.execute("SELECT * FROM evaluations WHERE run_key = ?", (key0,)).fetchall()
    db.close()

    proc = cli(*TINY, "--store", str(store))  # seeds 0 and 1: 0 is set aside, 1 runs
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert (
        f"set aside: the store {str(store)!r}: run {key0!r}: returns is not valid JSON ('oops')"
        in proc.stdout
    )
    assert (
        "plan: 2 runs" in proc.stdout
        and "1 set aside (damaged rows, above), 0 already complete, 1 to run" in (proc.stdout)
    )
    assert "summary: 1 completed" in proc.stdout and "Traceback" not in proc.stdout + proc.stderr
    db = sqlite3.connect(store)
    assert (
        db.execute("SELECT * FROM evaluations WHERE run_key = ?", (key0,)).fetchall() == damaged
    )  # untouched
    statuses = dict(db.execute("SELECT seed, status FROM runs").fetchall())
    db.close()
    assert statuses == {0: "completed", 1: "completed"}


# --- the fuzzer: every column of every table, damaged, read by every read command ---------------------


COLUMNS = {
    "runs": [
        "suite", "task_id", "task_version", "agent", "config", "seed", "budget", "steps", "error",
        "error_step", "progress_step", "attempts", "created_at", "started_at", "finished_at", "wall_s",
        "node", "provenance",
    ],
    "evaluations": [
        "step", "updates", "wall_s", "returns", "lengths", "successes", "return_mean", "return_std",
        "success_rate", "q_bias", "policy", "agent_returns",
    ],
    "train_metrics": ["step", "metrics"],
    "attempts": ["attempt", "started_at", "from_step", "provenance", "dirty_diff"],
}  # fmt: skip
_JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=4), inner, max_size=3),
    max_leaves=6,
)
VALUES = st.one_of(
    st.none(),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=30),
    st.binary(max_size=10),
    st.sampled_from(
        ["{", "[", '{"steps": 1e18}', '{"steps": 0}', "[null]", '"x"', "{}", "[]", "1e999", "-1"]
    ),
    st.builds(json.dumps, _JSON),
)


@pytest.fixture(scope="module")
def pristine(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _store(tmp_path_factory.mktemp("pristine") / "r.db")


@fuzz_settings(40)
@given(table=st.sampled_from(sorted(COLUMNS)), data=st.data(), value=VALUES)
def test_fuzz_every_column_damaged_every_reader_is_one_line_and_changes_nothing(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    pristine: Path,
    table: str,
    data: st.DataObject,
    value: object,
) -> None:
    column = data.draw(st.sampled_from(COLUMNS[table]))
    path = tmp_path / f"fuzz-{hashlib.sha256(repr((table, column, value)).encode()).hexdigest()[:12]}.db"
    path.write_bytes(pristine.read_bytes())
    key = "run_key" if table != "runs" else "key"
    db = sqlite3.connect(path)
    try:
        db.execute(f"UPDATE {table} SET {column} = ? WHERE {key} = 'k1'", (value,))  # noqa: S608
        db.commit()
    except sqlite3.IntegrityError:  # NOT NULL or CHECK refused the value: SQLite itself keeps it out
        return
    finally:
        db.close()
    before = _digest(path)
    for command in READERS:
        code = cli_module.main([*command, "--store", str(path)])
        out, err = capsys.readouterr()
        assert code in (0, 1, 2), (command, column, value, err)
        assert "Traceback" not in err + out, (command, column, value, err)
        if code:
            assert len(err.strip().splitlines()) == 1, (command, column, value, err)
        assert _digest(path) == before, (command, column, value)
    path.unlink()
