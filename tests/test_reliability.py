"""Nothing lost, ever: the store and checkpoints under crashes, links, full disks and bad files.

Every test here uses real SQLite files, real `viac-bench` processes (or the runner's real worker processes)
and real signals; the full-disk and read-only cases mount a small tmpfs (root only, else skipped).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import random
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import torch
from conftest import cli, make_distribution
from run_helpers import (
    PENDULUM,
    RUN_ARGS,
    cli_batch,
    eval_steps,
    needs_ray,
    popen_run,
    read_store,
    refused_in_one_batch,
)
from run_helpers import specs as _specs

from viac_bench.contracts import Budget
from viac_bench.results.store import SCHEMA_VERSION, Store
from viac_bench.run.driver import drive
from viac_bench.run.events import Evaluated
from viac_bench.run.executors.local import LocalExecutor
from viac_bench.run.plan import RunOptions, checkpoint_path
from viac_bench.run.worker import execute_job

VIAC = Path(sys.executable).with_name("viac-bench")


# --- helpers ------------------------------------------------------------------------------------------


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _wait(predicate: Callable[[], bool], timeout: float = 120.0, what: str = "") -> None:
    deadline = time.time() + timeout
    while not predicate():
        if time.time() > deadline:
            raise AssertionError(f"timed out waiting for {what or predicate}")
        time.sleep(0.05)


def _checkpoint_step(folder: Path) -> int:
    """The step of the checkpoint in `folder`, 0 when there is none (read while a worker replaces it)."""
    for path in folder.glob("*.pt"):
        with contextlib.suppress(Exception):
            return int(torch.load(path, map_location="cpu", weights_only=True)["step"])
    return 0


def _kill_group(p: subprocess.Popen) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.killpg(p.pid, signal.SIGKILL)
    p.wait()


def _one_line_error(proc: subprocess.CompletedProcess, needle: str, status: int | None = None) -> None:
    assert "Traceback" not in proc.stderr, proc.stderr
    assert needle in proc.stderr, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    assert proc.returncode != 0 if status is None else proc.returncode == status, proc.returncode


class _Holder:
    """Another process holding a write transaction on a store (as a sqlite3 shell left in BEGIN would)."""

    def __init__(self, db: Path) -> None:
        code = (
            "import sqlite3, sys; c = sqlite3.connect(sys.argv[1], isolation_level=None); "
            "c.execute('BEGIN IMMEDIATE'); print('held', flush=True); sys.stdin.read()"
        )
        self.proc = subprocess.Popen(
            [sys.executable, "-c", code, str(db)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
        )
        assert self.proc.stdout is not None and self.proc.stdout.readline().strip() == "held"

    def release(self) -> None:
        if self.proc.poll() is None:
            assert self.proc.stdin is not None
            self.proc.stdin.close()
            self.proc.wait(timeout=30)


@contextlib.contextmanager
def _tmpfs(path: Path, size: str) -> Iterator[Path]:
    """A small tmpfs at `path` (root only: skipped elsewhere), unmounted afterwards."""
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a small tmpfs needs root")
    path.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


def _remount(path: Path, mode: str) -> None:
    """Remount `path` read-only or read-write; `ro` is refused (busy) while a process that just exited still
    has a file there open for writing, so it is retried for a while."""
    deadline = time.time() + 30
    while True:
        done = subprocess.run(["mount", "-o", f"remount,{mode}", str(path)], capture_output=True, text=True)
        if done.returncode == 0:
            return
        if time.time() > deadline:
            raise AssertionError(f"remount,{mode} of {path} failed: {done.stderr.strip()}")
        time.sleep(0.5)


#: Env steps of a run that a test interrupts: long enough to be caught mid-run, short enough to redo.
LONG = 4000


def _args(steps: int, *extra: str) -> list[str]:
    """RUN_ARGS with `steps` env steps of random actions (learning starts at the last step, the latest `run`
    accepts: fast and exact), one torch thread (on a loaded machine more threads only wait for each other)."""
    starts = str(steps - 1)
    return [*RUN_ARGS, "--steps", str(steps), "--learning-starts", starts, "--torch-threads", "1", *extra]


#: A small td3 that learns from step 1000: a run busy with updates, yet quick on a loaded machine.
SMALL_LEARNER = ("--agents", "td3:hidden=32x32,batch_size=32", "--learning-starts", "1000")


def _popen(store: Path, steps: int, *extra: str) -> subprocess.Popen:
    return popen_run(store, *_args(steps)[len(RUN_ARGS) :], *extra)


def _rerun_completes(store: Path, steps: int, *extra: str) -> None:
    """A plain rerun of the same job completes it: every evaluation of the budget, once."""
    proc = cli("run", *_args(steps), *extra, "--store", str(store))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    _complete(store, steps)


def _complete(db: Path, steps: int, every: int = 200) -> None:
    """Every run of the store at `db` completed, with every evaluation of `steps` (read with plain SQLite)."""
    assert eval_steps(db) == list(range(every, steps + 1, every))
    assert {s for (s,) in read_store(db, "SELECT status FROM runs")} == {"completed"}
    assert read_store(db, "PRAGMA integrity_check") == [("ok",)]


@pytest.fixture(scope="module")
def completed_1000(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A store of one completed `_args(1000)` run, made once for the tests that read or damage a copy of it
    (`_copy_of`): the main file alone, which `test_a_run_ends_with_the_wal_in_the_main_file...` checks is
    the whole store."""
    done = tmp_path_factory.mktemp("completed") / "done.db"
    proc = cli("run", *_args(1000), "--store", str(done))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return done


def _copy_of(store: Path, dest: Path) -> Path:
    dest.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(store, dest)
    return dest


# --- 1. the checkpoint can be ahead of the store --------------------------------------------------------


@pytest.mark.slow
def test_a_checkpoint_ahead_of_a_killed_lagging_driver_still_gives_every_evaluation(tmp_path: Path) -> None:
    """The driver lags (another process holds the store's write lock) while its worker checkpoints on; the
    driver is SIGKILLed. The rerun resumes from a checkpoint the store never covered: the checkpoint carries
    the evaluations the store missed, so the run ends complete."""
    store, ckpts = tmp_path / "r.db", tmp_path / "checkpoints"
    p = _popen(store, LONG)
    holder: _Holder | None = None
    try:
        _wait(lambda: len(eval_steps(store)) >= 2, what="two stored evaluations")
        holder = _Holder(store)  # from here the driver cannot store anything
        stored = max(eval_steps(store))
        _wait(lambda: _checkpoint_step(ckpts) >= stored + 1000, what="a checkpoint ahead of the store")
        assert max(eval_steps(store)) == stored
    finally:
        _kill_group(p)
        if holder is not None:
            holder.release()
    assert max(eval_steps(store)) < _checkpoint_step(ckpts)  # the checkpoint is ahead of the store
    _rerun_completes(store, LONG)


class _LosesAnEvaluation(LocalExecutor):
    """A local executor whose transport loses one evaluation on its way to the driver."""

    def run(self, specs, options):  # noqa: ANN001, ANN202 - the executor protocol
        for event in super().run(specs, options):
            if isinstance(event, Evaluated) and event.record.step == 200:
                continue
            yield event


@pytest.mark.slow
def test_a_run_whose_evaluation_never_reached_the_store_is_failed_not_completed(tmp_path: Path) -> None:
    budget = Budget(steps=600, eval_every=200, eval_episodes=1, seeds=1, learning_starts=600)
    plan = _specs([PENDULUM], budget=budget)
    options = RunOptions(checkpoint_dir=tmp_path / "ckpt", torch_threads=1)
    with Store(tmp_path / "r.db") as s:
        summary = drive(plan, s, _LosesAnEvaluation(1), options)
        assert not summary.completed and plan[0].key in summary.failed
        run = s.run(plan[0].key)
        assert run.status == "failed" and "misses 1 of its 3 evaluations (steps 200)" in run.error, run
        summary = drive(plan, s, LocalExecutor(1), options)  # the next run redoes it
        assert summary.completed == [plan[0].key]
        assert [e["step"] for e in s.evaluations()] == [200, 400, 600]


@pytest.mark.slow
def test_status_flags_a_completed_run_with_a_gap_and_run_redoes_it(
    tmp_path: Path, completed_1000: Path
) -> None:
    """A store written before "completed" meant complete: a completed run missing an evaluation."""
    store = _copy_of(completed_1000, tmp_path / "r.db")
    con = sqlite3.connect(store)
    con.execute("DELETE FROM evaluations WHERE step = 400")
    con.commit()
    con.close()
    as_json, as_table, board = cli_batch(
        [["status", "--store", str(store), "--format", "json"], ["status", "--store", str(store)]]
        + [["leaderboard", "--store", str(store)]]
    )
    status = json.loads(as_json.stdout)
    assert status["incomplete"] == 1 and status["runs"][0]["complete"] is False
    table = as_table.stdout
    assert "1 completed run(s) INCOMPLETE" in table and "misses 1 evaluation(s) (steps 400)" in table
    # an incomplete run is no result
    assert board.returncode == 2 and "no completed runs with evaluations" in board.stderr
    proc = cli("run", *_args(1000), "--store", str(store))
    assert proc.returncode == 0 and "0 already complete" in proc.stdout, proc.stdout
    _complete(store, 1000)
    assert json.loads(cli("status", "--store", str(store), "--format", "json").stdout)["incomplete"] == 0


# --- 2. the WAL is part of the store --------------------------------------------------------------------


@pytest.mark.slow
def test_a_lost_wal_after_a_crash_is_a_gap_the_rerun_fills(tmp_path: Path) -> None:
    store, ckpts = tmp_path / "r.db", tmp_path / "checkpoints"
    p = _popen(store, LONG)
    try:
        _wait(lambda: _checkpoint_step(ckpts) >= 1000 and len(eval_steps(store)) >= 5, what="progress")
    finally:
        _kill_group(p)
    wal = store.with_name("r.db-wal")
    assert wal.stat().st_size > 0  # what this driver stored is in the WAL only
    wal.unlink()  # as a copy of results.db alone would be
    store.with_name("r.db-shm").unlink(missing_ok=True)
    assert len(eval_steps(store)) < _checkpoint_step(ckpts) // 200
    _rerun_completes(store, LONG)


@pytest.mark.slow
def test_a_run_ends_with_the_wal_in_the_main_file_and_backup_copies_a_live_store(
    tmp_path: Path, completed_1000: Path
) -> None:
    store = tmp_path / "r.db"
    p = _popen(store, LONG)
    try:
        _wait(lambda: len(eval_steps(store)) >= 5, what="evaluations")
        live = cli("backup", "--store", str(store), str(tmp_path / "copy.db"))  # while the driver writes
        assert live.returncode == 0, live.stderr
        assert cli("backup", "--store", str(store), str(tmp_path / "copy.db")).returncode == 2  # exists
    finally:
        _kill_group(p)
    copied = eval_steps(tmp_path / "copy.db")
    assert len(copied) >= 5 and copied == sorted(set(copied))
    assert not (tmp_path / "copy.db-wal").exists()  # one self-contained file

    done = completed_1000
    wal = done.with_name("done.db-wal")
    assert not wal.exists() or wal.stat().st_size == 0
    alone = tmp_path / "alone" / "done.db"
    alone.parent.mkdir()
    shutil.copy(done, alone)  # the main file alone is the whole store
    assert eval_steps(alone) == [200, 400, 600, 800, 1000]


# --- 3. one writer per store file, whatever path names it -----------------------------------------------


@pytest.mark.slow
def test_a_symlink_or_a_hard_link_to_a_store_in_use_is_refused(tmp_path: Path) -> None:
    store = tmp_path / "a" / "r.db"
    store.parent.mkdir()
    (tmp_path / "b").mkdir()
    symlink, hardlink = tmp_path / "b" / "sym.db", tmp_path / "b" / "hard.db"
    p = _popen(store, 10**6)  # far longer than the test: the first driver holds the store throughout
    try:
        _wait(lambda: len(eval_steps(store)) >= 1, what="a stored evaluation")
        symlink.symlink_to(store)
        os.link(store, hardlink)
        others = (store, symlink, hardlink)
        for proc in cli_batch([["run", *_args(10**6), "--store", str(other)] for other in others]):
            _one_line_error(proc, f"another viac-bench run (pid {p.pid}) is using the store", 2)
            assert "plan:" not in proc.stdout
    finally:
        _kill_group(p)


# --- 4. the leaderboard never overwrites a store ---------------------------------------------------------


@pytest.mark.slow
def test_leaderboard_out_refuses_the_store_its_files_and_any_sqlite_file(tmp_path: Path) -> None:
    from test_leaderboard import fill_classic

    store = fill_classic(tmp_path / "s.db")
    other = tmp_path / "other.db"
    sqlite3.connect(other).execute("CREATE TABLE notes (x)").connection.close()
    link = tmp_path / "link.md"
    link.symlink_to(store)
    before = {p: _digest(p) for p in (store, other)}
    outs = (store, tmp_path / "s.db-wal", tmp_path / "s.db-shm", other, link)
    for proc in cli_batch([["leaderboard", "--store", str(store), "--out", str(out)] for out in outs]):
        _one_line_error(proc, "--out", 2)
    assert {p: _digest(p) for p in (store, other)} == before
    assert not (tmp_path / "s.db-wal").exists() and not (tmp_path / "s.db-shm").exists()
    assert cli("leaderboard", "--store", str(store), "--out", str(tmp_path / "b.md")).returncode == 0


# --- 5. read commands never write --------------------------------------------------------------------------

READ_COMMANDS = [["status"], ["results"], ["leaderboard"], ["results", "--format", "json"]]


def _files(folder: Path) -> dict[str, str]:
    return {p.name: _digest(p) for p in folder.iterdir() if p.is_file()}


@pytest.mark.parametrize("command", READ_COMMANDS, ids=lambda c: "-".join(c))
def test_read_commands_refuse_another_programs_database_and_leave_it_untouched(
    tmp_path: Path, command: list[str]
) -> None:
    db = tmp_path / "notes.db"
    con = sqlite3.connect(db)
    con.execute("CREATE TABLE notes (body TEXT)")
    con.execute("INSERT INTO notes VALUES ('mine')")
    con.commit()
    con.close()
    before = _files(tmp_path)
    proc = cli(*command, "--store", str(db))
    _one_line_error(proc, "not a viac-bench store", 2)
    assert _files(tmp_path) == before  # no tables added, no WAL switch, no journal
    assert sqlite3.connect(db).execute("PRAGMA journal_mode").fetchone()[0] == "delete"


@pytest.mark.slow
def test_run_refuses_another_programs_database_too(tmp_path: Path) -> None:
    db = tmp_path / "notes.db"
    sqlite3.connect(db).execute("CREATE TABLE notes (body TEXT)").connection.close()
    before = _files(tmp_path)
    _one_line_error(cli("run", *_args(400), "--store", str(db)), "not a viac-bench store", 2)
    assert _files(tmp_path) == before


def test_results_of_dev_null_writes_no_journal() -> None:
    journal = Path("/dev/null-journal")
    existed = journal.exists()
    _one_line_error(cli("results", "--store", "/dev/null"), "not a regular file", 2)
    assert journal.exists() == existed


@pytest.mark.parametrize("version", [SCHEMA_VERSION + 1, -3])
@pytest.mark.slow
def test_newer_and_negative_schema_versions_are_refused_untouched(tmp_path: Path, version: int) -> None:
    db = tmp_path / "r.db"
    Store(db).close()
    con = sqlite3.connect(db)
    con.execute("PRAGMA journal_mode=DELETE")  # a copy made elsewhere: not in WAL mode
    con.execute(f"PRAGMA user_version={version}")
    con.close()
    before = _files(tmp_path)
    needle = "newer than this viac-bench reads" if version > 0 else "is not a viac-bench store"
    commands = (["status"], ["results"], ["leaderboard"], ["run", *_args(400)])
    for proc in cli_batch([[*command, "--store", str(db)] for command in commands]):
        _one_line_error(proc, needle, 2)
    assert _files(tmp_path) == before  # its journal mode not switched to WAL either


@pytest.mark.slow
def test_a_store_in_a_read_only_folder_reads_and_run_refuses_it_before_the_plan(
    tmp_path: Path, completed_1000: Path
) -> None:
    with _tmpfs(tmp_path / "ro", "64m") as folder:
        clean, crashed = _copy_of(completed_1000, folder / "clean.db"), folder / "crashed.db"
        p = _popen(crashed, LONG)
        try:
            _wait(lambda: len(eval_steps(crashed)) >= 2, what="evaluations")
        finally:
            _kill_group(p)  # its WAL and -shm stay beside it
        steps = eval_steps(crashed)
        _remount(folder, "ro")
        try:
            reads = [
                [*c, "--store", str(db)]
                for db in (clean, crashed)
                for c in (*READ_COMMANDS[:2], READ_COMMANDS[3])
            ]
            reads.append(["leaderboard", "--store", str(clean)])
            *done, proc = cli_batch([*reads, ["run", *_args(1000), "--store", str(clean)]])
            for read in done:
                assert read.returncode == 0, read.stderr
            for db, want in ((clean, [200, 400, 600, 800, 1000]), (crashed, steps)):
                (as_json,) = [r for r in done if r.args[:-1] == [*READ_COMMANDS[3], "--store", str(db)]]
                rows = json.loads(as_json.stdout)
                assert [r["step"] for r in rows][: len(want)] == want
            _one_line_error(proc, "is read-only", 2)
            assert "plan:" not in proc.stdout
        finally:
            _remount(folder, "rw")


# --- 6, 7, 8. checkpoints are checked; a bad one is set aside; leftovers are cleaned ------------------

BUDGET4 = Budget(steps=800, eval_every=200, eval_episodes=1, seeds=1, learning_starts=800)


class _Log:
    """A reporter that keeps what it is shown."""

    def __init__(self) -> None:
        self.lines: list[str] = []

    def event(self, spec, event) -> None:  # noqa: ANN001 - the reporter protocol
        if hasattr(event, "message"):
            self.lines.append(event.message)

    def message(self, text: str) -> None:
        self.lines.append(text)


class _InProcess:
    """An executor that runs each job in this process through the real worker code (`execute_job`) and
    stops it, as Ctrl-C would, right after its evaluation at `stop_at`: a deterministic interruption."""

    def __init__(self, stop_at: int) -> None:
        self.stop_at = stop_at

    def run(self, jobs, options):  # noqa: ANN001, ANN202 - the executor protocol
        for job in jobs:
            events: list = []

            def done(events: list = events) -> bool:
                return any(isinstance(e, Evaluated) and e.record.step >= self.stop_at for e in events)

            execute_job(job, options, events.append, done)
            yield from events

    def cancel(self) -> None: ...

    def abort(self) -> None: ...


def _interrupted(tmp_path: Path, seed: int = 0, step: int = 400) -> tuple[Path, RunOptions, list]:
    """A store and a checkpoint of a Pendulum run stopped at `step` (of BUDGET4's 800)."""
    plan = _specs([PENDULUM], seeds=(seed,), budget=BUDGET4)
    options = RunOptions(checkpoint_dir=tmp_path / "ckpt", torch_threads=1)
    with Store(tmp_path / "r.db") as s:
        summary = drive(plan, s, _InProcess(step), options)
        assert summary.interrupted == [plan[0].key]
        assert [e["step"] for e in s.evaluations()] == list(range(200, step + 1, 200))
    return tmp_path / "r.db", options, plan


def _resume(db: Path, options: RunOptions, plan: list) -> tuple[list[str], list[int]]:
    log = _Log()
    with Store(db) as s:
        summary = drive(plan, s, LocalExecutor(1), options, reporter=log)
        assert summary.completed == [plan[0].key], summary
        steps = [e["step"] for e in s.evaluations(plan[0].key)]
    return log.lines, steps


@pytest.mark.slow
def test_a_renamed_checkpoint_of_another_seed_is_set_aside(tmp_path: Path) -> None:
    _, options, seed1 = _interrupted(tmp_path, seed=1)
    seed0 = _specs([PENDULUM], seeds=(0,), budget=BUDGET4)
    mine = checkpoint_path(options.checkpoint_dir, seed0[0].key)
    checkpoint_path(options.checkpoint_dir, seed1[0].key).rename(mine)
    lines, steps = _resume(tmp_path / "fresh.db", options, seed0)
    assert steps == [200, 400, 600, 800]
    (note,) = [line for line in lines if "set aside" in line]
    assert str(mine) in note and f"belongs to '{seed1[0].key}'" in note and "restarts from step 0" in note
    assert mine.with_name(mine.name + ".bad").exists()


def _edit(path: Path, change: Callable[[dict], None]) -> None:
    payload = torch.load(path, map_location="cpu", weights_only=True)
    change(payload)
    torch.save(payload, path)


@pytest.mark.slow
def test_a_checkpoint_edited_to_a_step_past_the_budget_cannot_complete_a_run(tmp_path: Path) -> None:
    db, options, plan = _interrupted(tmp_path)
    path = checkpoint_path(options.checkpoint_dir, plan[0].key)

    def far(p: dict) -> None:
        p["step"] = p["run"]["step"] = 10**9

    _edit(path, far)
    lines, steps = _resume(db, options, plan)
    assert steps == [200, 400, 600, 800]
    assert any("its step 1000000000 is outside this run's budget (1 to 800)" in line for line in lines), lines


@pytest.mark.slow
def test_a_checkpoint_that_drops_its_evaluations_is_set_aside(tmp_path: Path) -> None:
    db, options, plan = _interrupted(tmp_path)
    path = checkpoint_path(options.checkpoint_dir, plan[0].key)
    _edit(path, lambda p: p["history"][plan[0].key]["evaluations"].pop(0))
    lines, steps = _resume(db, options, plan)
    assert steps == [200, 400, 600, 800]
    assert any("carries 1 evaluation(s) (steps 400), but its step 400 needs the 2" in line for line in lines)


def _one_seed_layout(p: dict) -> None:
    """A one-seed job's state in the layout before one- and many-seed jobs shared theirs (one buffer, RNG
    and episode count, not lists of them), as format 2 wrote it for its first days."""
    run = p["run"]
    (buffer,), (rng,), (episodes,), (her,) = run["buffers"], run["rngs"], run["episodes"], run["her"]
    p["run"] = {
        "agent": run["agent"],
        "buffer": buffer,
        "rng": rng,
        "step": run["step"],
        "updates": run["updates"],
        "episodes": episodes,
        "her": her,
    }


def _as_format_1(p: dict) -> None:
    """A checkpoint as format 1 wrote it: the one-seed layout, and no records (`history`)."""
    _one_seed_layout(p)
    p["format"] = 1
    del p["history"]


@pytest.mark.parametrize(
    ("old", "reason"),
    [
        (_as_format_1, "it has format 1, from another viac-bench; this one reads format 2"),
        (_one_seed_layout, "it does not fit this run (KeyError: 'seeds')"),
    ],
    ids=["format-1", "one-seed-layout"],
)
@pytest.mark.slow
def test_a_checkpoint_of_an_earlier_viac_bench_is_set_aside_in_one_line_and_the_run_restarts(
    tmp_path: Path, old: Callable[[dict], None], reason: str
) -> None:
    """Such a checkpoint is not resumed, even where the store holds every evaluation up to its step: it is
    set aside (kept, byte for byte) with one line naming why, and the run restarts from step 0, each
    evaluation stored once."""
    db, options, plan = _interrupted(tmp_path)
    path = checkpoint_path(options.checkpoint_dir, plan[0].key)
    _edit(path, old)
    written = path.read_bytes()
    lines, steps = _resume(db, options, plan)
    assert steps == [200, 400, 600, 800]
    assert not any("resumed from the checkpoint" in line for line in lines), lines
    (note,) = [line for line in lines if "set aside" in line]
    assert note.startswith(f"checkpoint {path} set aside as {path.name}.bad: {reason}"), note
    assert "restarts from step 0" in note and "\n" not in note
    assert path.with_name(path.name + ".bad").read_bytes() == written


def _unsafe(path: Path, marker: Path) -> None:
    class Evil:
        def __reduce__(self):  # noqa: ANN204
            return (os.system, (f"touch {marker}",))

    torch.save({"format": 2, "payload": Evil()}, path)


CORRUPTIONS: dict[str, Callable[[Path, Path], None]] = {
    "truncated": lambda p, _: p.write_bytes(p.read_bytes()[: p.stat().st_size // 2]),
    "empty": lambda p, _: p.write_bytes(b""),
    "garbage": lambda p, _: p.write_bytes(random.Random(0).randbytes(4096)),
    "unsafe-pickle": _unsafe,
}


@pytest.mark.parametrize("kind", sorted(CORRUPTIONS))
@pytest.mark.slow
def test_an_unloadable_checkpoint_is_set_aside_in_one_line_and_the_run_restarts(
    tmp_path: Path, kind: str
) -> None:
    db, options, plan = _interrupted(tmp_path)
    path = checkpoint_path(options.checkpoint_dir, plan[0].key)
    marker = tmp_path / "executed"
    CORRUPTIONS[kind](path, marker)
    bad = path.read_bytes()
    leftover = path.with_name(f".{path.name}.12345.tmp")  # a write killed half-way (8)
    leftover.write_bytes(bad[:100])
    lines, steps = _resume(db, options, plan)
    assert steps == [200, 400, 600, 800] and not marker.exists()  # nothing in it was executed
    (note,) = [line for line in lines if "set aside" in line]
    assert (
        note.startswith(f"checkpoint {path} set aside as {path.name}.bad: ")
        and "restarts from step 0" in note
    )
    assert "\n" not in note and "\x1b" not in note and "weights_only=False" not in note
    assert "Re-running" not in note and "trust" not in note
    assert path.with_name(path.name + ".bad").read_bytes() == bad  # kept for inspection
    assert not leftover.exists() and any(f"removed {leftover.name}" in line for line in lines)
    assert not list(options.checkpoint_dir.glob("*.pt"))


def test_stored_errors_are_one_plain_line(tmp_path: Path) -> None:
    with Store(tmp_path / "r.db") as s:
        s.upsert_run(
            key="k",
            suite="s",
            task_id="t",
            task_version=1,
            agent="a",
            config={},
            seed=0,
            budget={"steps": 2, "eval_every": 1},
        )
        s.finish_run(
            "k", "failed", error="\x1b[1mRuntimeError: boom\x1b[0m\n  hint: try weights_only=False\n"
        )
        assert s.run("k").error == "RuntimeError: boom"


# --- 9. faults: one line, non-zero, nothing lost ---------------------------------------------------------


@pytest.mark.slow
def test_a_full_disk_under_the_store_is_one_line_and_loses_nothing(tmp_path: Path) -> None:
    with _tmpfs(tmp_path / "small", "2m") as disk:
        store = disk / "r.db"
        args = [*_args(LONG), "--checkpoint-dir", str(tmp_path / "ckpt"), "--store", str(store)]
        p = subprocess.Popen(
            [str(VIAC), "run", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        try:
            _wait(lambda: len(eval_steps(store)) >= 3, what="evaluations")
            filler = disk / "filler"
            with contextlib.suppress(OSError), filler.open("wb") as f:
                while True:  # fill the disk to the last byte
                    f.write(b"\0" * 65536)
                    f.flush()
            out, err = p.communicate(timeout=300)
        finally:
            if p.poll() is None:
                p.kill()
        assert p.returncode == 1 and "Traceback" not in err, err
        lines = [line for line in err.splitlines() if line.strip()]
        assert len(lines) == 1 and "is full" in lines[0] and "free space and rerun" in lines[0], err
        kept = eval_steps(store)
        filler.unlink()
        assert read_store(store, "PRAGMA integrity_check") == [("ok",)]
        proc = cli("run", *args)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        steps = eval_steps(store)
        assert steps == list(range(200, LONG + 1, 200)) and set(kept) <= set(steps)


@pytest.mark.slow
def test_a_full_disk_under_the_checkpoints_fails_the_run_cleanly(tmp_path: Path) -> None:
    with _tmpfs(tmp_path / "small", "1m") as disk:  # a checkpoint needs about 3 MB
        args = [*_args(600), "--checkpoint-dir", str(disk), "--store", str(tmp_path / "r.db")]
        proc = cli("run", *args)
        assert proc.returncode == 1 and "No space left on device" in proc.stdout, proc.stdout
        assert not list(disk.iterdir())  # no temporary file left behind
        status = json.loads(cli("status", "--store", str(tmp_path / "r.db"), "--format", "json").stdout)
        (run,) = status["runs"]
        assert run["status"] == "failed" and "\n" not in run["error"]
    proc = cli("run", *_args(600), "--store", str(tmp_path / "r.db"))  # checkpoints on a disk with room
    assert proc.returncode == 0, proc.stdout
    _complete(tmp_path / "r.db", 600)


@pytest.mark.slow
def test_a_write_lock_held_elsewhere_is_waited_for_then_one_line(tmp_path: Path) -> None:
    store = tmp_path / "r.db"
    Store(store).close()
    env = {**os.environ, "VIAC_BENCH_STORE_TIMEOUT": "2"}
    holder = _Holder(store)
    try:
        before = _digest(store)
        proc = subprocess.run(
            [str(VIAC), "run", *_args(600), "--store", str(store)], capture_output=True, text=True, env=env
        )
        _one_line_error(proc, "stayed locked by another process for 2 s", 1)
        assert _digest(store) == before
    finally:
        holder.release()

    # Mid-run: the runs stop and checkpoint; the rerun completes them.
    p = subprocess.Popen(
        [str(VIAC), "run", *_args(LONG), "--store", str(store)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        _wait(lambda: len(eval_steps(store)) >= 2, what="evaluations")
        holder = _Holder(store)
        _, err = p.communicate(timeout=300)
    finally:
        holder.release()
        if p.poll() is None:
            p.kill()
    assert p.returncode == 1 and "stayed locked" in err and "Traceback" not in err, err
    assert len([line for line in err.splitlines() if line.strip()]) == 1, err
    # whether its worker stopped it or finished it, the run's checkpoint stays: the store has not its end
    assert list((tmp_path / "checkpoints").glob("*.pt"))

    # A lock released within the wait: the write goes through (retried with backoff).
    proc = subprocess.Popen(
        [str(VIAC), "run", *_args(LONG), "--store", str(store)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "VIAC_BENCH_STORE_TIMEOUT": "60"},
    )
    holder = _Holder(store)
    time.sleep(3)
    holder.release()
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, out + err
    _complete(store, LONG)


@pytest.mark.slow
def test_a_damaged_store_is_one_line_for_every_command(tmp_path: Path, completed_1000: Path) -> None:
    store = _copy_of(completed_1000, tmp_path / "r.db")
    page = int(read_store(store, "PRAGMA page_size")[0][0])
    data = bytearray(store.read_bytes())
    for start in range(page, len(data), page):  # every page but the first (the schema) is garbage
        data[start : start + page] = os.urandom(page)
    store.write_bytes(bytes(data))
    before = _digest(store)
    reads = [[*command, "--store", str(store)] for command in (["status"], ["results"], ["leaderboard"])]
    *done, run = cli_batch([*reads, ["run", *_args(1000), "--store", str(store)]])
    for proc in done:
        _one_line_error(proc, "is damaged", 1)
    assert _digest(store) == before
    _one_line_error(run, "is damaged", 1)


@pytest.mark.slow
def test_a_huge_budget_edited_into_the_store_is_named_as_its_row_not_the_machines_limit(
    tmp_path: Path, completed_1000: Path
) -> None:
    """`steps=1e18` edited into a stored budget: `run` sets the run aside in one line naming its key, the
    column and the value (it once built that schedule and reported the machine's limit: out of memory), and
    `status` says the same line; the row stays as edited."""
    store = _copy_of(completed_1000, tmp_path / "r.db")
    ((key, budget),) = read_store(store, "SELECT key, budget FROM runs")
    edited = {**json.loads(budget), "steps": "STEPS"}
    db = sqlite3.connect(store)
    db.execute("UPDATE runs SET budget = ?", (json.dumps(edited).replace('"STEPS"', "1e18"),))
    db.commit()
    db.close()
    run, status = cli_batch([["run", *_args(1000), "--store", str(store)], ["status", "--store", str(store)]])
    line = f"run {key!r}: budget has steps = 1e+18, not an integer >= 1"
    assert run.returncode == 1 and f"set aside: the store {str(store)!r}: {line}" in run.stdout, run.stdout
    assert "out of memory" not in run.stdout + run.stderr and "Traceback" not in run.stdout + run.stderr
    _one_line_error(status, line, 1)
    assert read_store(store, "SELECT budget FROM runs")[0][0] == json.dumps(edited).replace('"STEPS"', "1e18")


@pytest.mark.slow
def test_a_second_ctrl_c_aborts_in_one_line_and_a_restart_from_step_0_must_be_asked_for(
    tmp_path: Path,
) -> None:
    store = tmp_path / "r.db"
    p = _popen(store, 2000, *SMALL_LEARNER)  # learning keeps it busy between the two signals
    _wait(lambda: _checkpoint_step(tmp_path / "checkpoints") >= 1200, what="a checkpoint while learning")
    os.killpg(p.pid, signal.SIGINT)
    time.sleep(0.05)  # the runs now head for their next evaluation, 200 steps of updates away
    os.killpg(p.pid, signal.SIGINT)
    out, _ = p.communicate(timeout=120)
    assert p.returncode == 130 and "Traceback" not in out, out
    assert "aborted (asked twice to stop)" in out
    with Store(store, read_only=True) as s:
        assert {r.status for r in s.runs()} == {"interrupted"}
    # Resumed with another --checkpoint-dir, the run would restart from step 0 and replace its stored
    # evaluations: refused in one line, the store untouched; a dry run says so; --yes restarts it.
    stored, before = eval_steps(store), _digest(store)
    assert stored[-1] >= 1200
    args = [
        *_args(2000),
        *SMALL_LEARNER,
        "--checkpoint-dir",
        str(tmp_path / "elsewhere"),
        "--store",
        str(store),
    ]
    refused = cli("run", *args)
    _one_line_error(refused, "holds no checkpoint of it with its seeds batched as now", 2)
    assert "--yes to restart them from step 0" in refused.stderr
    assert _digest(store) == before and eval_steps(store) == stored
    dry = cli("run", *args, "--dry-run")
    assert dry.returncode == 0 and "would restart from step 0: " in dry.stdout, dry.stdout + dry.stderr
    restarted = cli("run", *args, "--yes")
    assert restarted.returncode == 0, restarted.stdout + restarted.stderr
    _complete(store, 2000)
    with Store(store, read_only=True) as s:
        (run,) = s.runs()
        assert s.attempts([run.key])[run.key][-1].from_step == 0  # it started over, as asked


@pytest.mark.slow
def test_a_bad_malloc_choice_is_refused_before_anything_starts(tmp_path: Path) -> None:
    env = {**os.environ, "VIAC_BENCH_MALLOC": "fastest"}
    proc = subprocess.run(
        [str(VIAC), "run", *_args(400), "--store", str(tmp_path / "r.db")],
        capture_output=True,
        text=True,
        env=env,
    )
    _one_line_error(proc, "VIAC_BENCH_MALLOC='fastest' is not a choice; valid: tuned, default", 2)
    assert not (tmp_path / "r.db").exists()


@contextlib.contextmanager
def _pids_limit(tasks: int) -> Iterator[Callable[[], None]]:
    """A pids cgroup that lets its members have at most `tasks` processes and threads in all (the OS then
    refuses the next fork or thread with EAGAIN, as a ulimit -u would; root is not exempt from it). Yields
    a `preexec_fn` that puts a child process in it. Skipped where no writable pids controller is mounted."""
    import uuid

    v1, v2 = Path("/sys/fs/cgroup/pids"), Path("/sys/fs/cgroup")
    if (v1 / "cgroup.procs").exists():
        base = v1
    elif (v2 / "cgroup.subtree_control").exists() and "pids" in (v2 / "cgroup.subtree_control").read_text():
        base = v2
    else:
        pytest.skip("no pids cgroup controller mounted here")
    group = base / f"vb-test-{uuid.uuid4().hex[:8]}"
    try:
        group.mkdir()
        (group / "pids.max").write_text(str(tasks))
    except OSError as exc:
        with contextlib.suppress(OSError):
            group.rmdir()
        pytest.skip(f"no writable pids cgroup here ({exc})")

    def enter() -> None:
        (group / "cgroup.procs").write_text(str(os.getpid()))

    try:
        yield enter
    finally:
        _wait(
            lambda: not (group / "cgroup.procs").read_text().strip(), timeout=60, what="the cgroup to empty"
        )
        group.rmdir()


#: A child that must not start BLAS or OpenMP threads of its own (they would take the limit first).
ONE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def test_the_os_refusing_a_thread_is_the_machines_limit_not_a_plugins_failure(tmp_path: Path) -> None:
    root = make_distribution(
        tmp_path / "dist",
        "vb-threaded",
        "1.0",
        "[viac_bench.tasks]\nthreaded = vb_threaded:SUITE\n",
        {"vb_threaded.py": "import threading\nthreading.Thread(target=print).start()\nSUITE = None\n"},
    )
    env = {**os.environ, **ONE_THREAD, "PYTHONPATH": str(root)}
    with _pids_limit(1) as enter:  # the process itself, and not one thread more
        proc = subprocess.run(
            [str(VIAC), "list", "suites"],
            capture_output=True,
            text=True,
            env=env,
            preexec_fn=enter,
            timeout=300,
        )
    _one_line_error(proc, "the machine's limit, while loading suite 'threaded'", 1)
    assert "failed to load" not in proc.stderr and "can't start new thread" in proc.stderr


#: An address space limit (`ulimit -v`, in KiB) the torch-free driver lives under, but too small for the OS
#: to map libtorch (hundreds of MB) into.
NO_ROOM_FOR_TORCH = 300_000


def _address_space_limit(kib: int) -> Callable[[], None]:
    def enter() -> None:
        import resource

        resource.setrlimit(resource.RLIMIT_AS, (kib * 1024, resource.getrlimit(resource.RLIMIT_AS)[1]))

    return enter


@pytest.mark.slow
def test_the_os_refusing_to_map_libtorch_is_the_machines_limit_not_a_faulty_agent(tmp_path: Path) -> None:
    """Under `ulimit -v`, where libtorch cannot be mapped: loading a plugin that imports torch is the
    machine's limit (it was "agent ... failed to load"), and a run fails in one line naming the limit and
    the library, once (it was a traceback per attempt and two retries)."""
    root = make_distribution(
        tmp_path / "dist",
        "vb-torchy",
        "1.0",
        "[viac_bench.agents]\ntorchy = vb_torchy:PLUGIN\n",
        {"vb_torchy.py": "import torch\nPLUGIN = None\n"},
    )
    store = tmp_path / "r.db"
    calls = [
        (["list", "agents"], {"PYTHONPATH": str(root)}),
        (["run", *_args(400), "--store", str(store)], {}),
    ]
    listing, run = (
        subprocess.run(
            [str(VIAC), *args],
            capture_output=True,
            text=True,
            env={**os.environ, **ONE_THREAD, **extra},
            preexec_fn=_address_space_limit(NO_ROOM_FOR_TORCH),
            timeout=300,
        )
        for args, extra in calls
    )
    limit = f"under the process's address space limit (ulimit -v {NO_ROOM_FOR_TORCH}"
    _one_line_error(listing, "the machine's limit, while loading agent '", 1)  # the first that imports torch
    assert "the OS refused to map the library libtorch" in listing.stderr and limit in listing.stderr
    assert "failed to load" not in listing.stderr
    out = run.stdout + run.stderr
    assert run.returncode == 1 and "Traceback" not in out and "worker died" not in out, out
    (failed,) = [line for line in run.stdout.splitlines() if line.startswith("[") and "failed" in line]
    assert "the machine's limit: the OS refused to map the library libtorch" in failed and limit in failed
    with Store(store, read_only=True) as s:
        (row,) = s.runs()
        assert row.status == "failed" and "libtorch" in (row.error or "") and not s.evaluations()


@pytest.mark.slow
def test_the_os_refusing_a_worker_process_is_one_line_and_loses_nothing(tmp_path: Path) -> None:
    store = tmp_path / "r.db"
    env = {**os.environ, **ONE_THREAD}
    with _pids_limit(2) as enter:  # the driver and multiprocessing's resource tracker: no worker
        proc = subprocess.run(
            [str(VIAC), "run", *_args(400), "--store", str(store)],
            capture_output=True,
            text=True,
            env=env,
            preexec_fn=enter,
            timeout=300,
        )
    _one_line_error(
        proc, "the machine's limit, while starting a worker for classic/Pendulum-v1 td3 seed 0", 1
    )
    assert "refused a new process or thread (EAGAIN)" in proc.stderr and "plugin" not in proc.stderr
    with Store(store, read_only=True) as s:
        assert [r.status for r in s.runs()] == ["pending"]  # it never started: still pending, nothing changed
    assert cli("run", *_args(400), "--store", str(store)).returncode == 0
    _complete(store, 400)


# --- 10. values out of range before anything starts --------------------------------------------------------


OUT_OF_RANGE = [
    (["--steps", str(2**64)], "--steps must be at most 2^63 - 1"),
    (["--seed-list", f"0,{2**64}"], "seeds must be at most 2^63 - 1"),
    (["--seeds", "1000000000"], "--seeds 1000000000 plans more runs than one `viac-bench run` takes"),
    (
        ["--tasks", "Pendulum", "--seed-list", ",".join(map(str, range(20000))), "--agents", "td3", "sac"]
        + ["td3+expectile", "sac+expectile", "td3+bon:n=4", "sac+pg"],
        "the plan has 120,000 runs (1 tasks x 6 agents x 20000 seeds)",
    ),
    (["--torch-threads", "1000000"], "--torch-threads must be between 1 and"),
    (["--torch-threads", "0"], "--torch-threads must be between 1 and"),
    (["--checkpoint-every", "-5"], "--checkpoint-every must be > 0, got -5"),
    (["--log-every", "nan"], "--log-every must be a number of seconds > 0, got nan"),
    (["--log-every", "-1"], "--log-every must be a number of seconds > 0, got -1.0"),
    (["--eval-episodes", "1000000000"], "--eval-episodes must be at most 10,000"),
]


@pytest.fixture(scope="module")
def out_of_range_runs(
    tmp_path_factory: pytest.TempPathFactory,
) -> list[tuple[Path, subprocess.CompletedProcess]]:
    """Every case below, refused in one subprocess (`cli_batch`: each result carries its own seconds)."""
    folder = tmp_path_factory.mktemp("out-of-range")
    return refused_in_one_batch(folder, [["run", "--suite", "classic", *args] for args, _ in OUT_OF_RANGE])


@pytest.mark.slow
@pytest.mark.parametrize(("args", "needle"), OUT_OF_RANGE)
def test_values_out_of_range_are_refused_before_anything_starts(
    out_of_range_runs: list[tuple[Path, subprocess.CompletedProcess]], args: list[str], needle: str
) -> None:
    store, proc = out_of_range_runs[OUT_OF_RANGE.index((args, needle))]
    _one_line_error(proc, needle, 2)
    assert not store.exists() and proc.args[-1] < 60


# --- 11. SIGTERM is one Ctrl-C ------------------------------------------------------------------------


def _group(pgid: int) -> list[str]:
    """The live (not zombie) processes of process group `pgid`, by name."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError, ValueError, IndexError):
            text = stat.read_text()
            name, rest = text[text.index("(") + 1 : text.rindex(")")], text[text.rindex(")") + 2 :].split()
            if int(rest[2]) == pgid and rest[0] != "Z":
                out.append(name)
    return out


@pytest.mark.parametrize(
    ("executor", "target"),
    [("local", "driver"), ("local", "group"), pytest.param("ray", "driver", marks=needs_ray)],
)
@pytest.mark.slow
def test_sigterm_checkpoints_marks_interrupted_and_resumes(
    tmp_path: Path, executor: str, target: str
) -> None:
    store = tmp_path / "r.db"
    p = _popen(store, LONG, "--executor", executor)
    _wait(lambda: _checkpoint_step(tmp_path / "checkpoints") > 0, what="a checkpoint")
    if target == "driver":
        os.kill(p.pid, signal.SIGTERM)
    else:
        os.killpg(p.pid, signal.SIGTERM)
    out, _ = p.communicate(timeout=300)
    assert p.returncode == 128 + signal.SIGTERM and "stopping (SIGTERM)" in out and "Traceback" not in out, (
        out
    )
    # Nothing it started outlives it (its workers; with Ray, the instance it started and its agents)
    # for longer than their own shutdown.
    _wait(lambda: not _group(p.pid), timeout=20, what="the driver's processes to end")
    wal = store.with_name("r.db-wal")
    assert not wal.exists() or wal.stat().st_size == 0  # the main file alone holds the store (2)
    status = json.loads(cli("status", "--store", str(store), "--format", "json").stdout)
    assert [r["status"] for r in status["runs"]] == ["interrupted"] and status["counts"]["running"] == 0
    with Store(store, read_only=True) as s:
        assert s.run(status["runs"][0]["key"]).error == "stopped by the user"
    _rerun_completes(store, LONG)


@pytest.mark.slow
def test_status_and_the_leaderboard_show_the_runs_of_a_killed_driver_as_interrupted(tmp_path: Path) -> None:
    store = tmp_path / "r.db"
    p = _popen(store, 50000)  # still running when killed
    try:
        _wait(lambda: len(eval_steps(store)) >= 1, what="an evaluation")
        live = json.loads(cli("status", "--store", str(store), "--format", "json").stdout)
        assert [r["status"] for r in live["runs"]] == ["running"]
        # the leaderboard counts the runs it leaves out as status does
        board = cli("leaderboard", "--store", str(store))
        assert board.returncode == 2 and "for suite 'classic' (1 running)" in board.stderr, board.stderr
    finally:
        _kill_group(p)
    gone = json.loads(cli("status", "--store", str(store), "--format", "json").stdout)
    assert [r["status"] for r in gone["runs"]] == ["interrupted"] and "driver is gone" in gone["runs"][0][
        "error"
    ]
    board = cli("leaderboard", "--store", str(store))
    assert board.returncode == 2 and "for suite 'classic' (1 interrupted)" in board.stderr, board.stderr


# --- 12. exports ------------------------------------------------------------------------------------------

FORMULAS = ['=HYPERLINK("http://x")', "+1+1", "-2+3", "@SUM(A1)", "\tcmd", "\rcmd"]
#: Names matplotlib's mathtext fails on when read as math (each raised ValueError before the fix).
MATHTEXT = ["td3 $\\foo$", "a$^$b", "cost $5"]


def _crafted_store(path: Path) -> Path:
    with Store(path) as s:
        for i, name in enumerate([*FORMULAS, *MATHTEXT]):
            key = f"k{i}"
            s.upsert_run(
                key=key,
                suite="classic",
                task_id="classic/Pendulum-v1",
                task_version=1,
                agent=name,
                config={},
                seed=0,
                budget={"steps": 2000, "eval_every": 1000, "eval_episodes": 1},
            )
            s.mark_running(key)
            for step in (1000, 2000):
                s.add_evaluation(
                    key, step=step, updates=step, wall_s=1.0, returns=[-150.5 - i], lengths=[200]
                )
            s.finish_run(key, "completed")
    return path


def _csv(*args: str) -> list[list[str]]:
    """The CSV a `viac-bench` command prints, read as a spreadsheet would: byte for byte (text-mode pipes
    would turn the CR inside a quoted cell into a newline)."""
    import csv
    import io

    proc = subprocess.run([str(VIAC), *args], capture_output=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return list(csv.reader(io.StringIO(proc.stdout.decode(), newline="")))


@pytest.mark.slow
def test_csv_exports_neutralize_formulas_and_keep_numbers(tmp_path: Path) -> None:
    store = _crafted_store(tmp_path / "r.db")
    header, *rows = _csv("results", "--store", str(store))
    records = [dict(zip(header, row, strict=True)) for row in rows]
    agents = {r["agent"] for r in records}
    assert agents >= {"'" + f for f in FORMULAS} and not agents & set(FORMULAS)
    assert {r["return_mean"] for r in records} >= {"-150.5", "-151.5"}  # numbers stay numbers
    cells = [c for row in _csv("leaderboard", "--store", str(store), "--format", "csv") for c in row]
    starts = ("=", "+", "@", "\t", "\r")
    assert not [c for c in cells if c.startswith(starts)], [c for c in cells if c.startswith(starts)]
    assert not [c for c in cells if c.startswith("-") and not _number(c)]
    assert any(_number(c) and c.startswith("-") for c in cells)


def _number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


@pytest.mark.slow
def test_names_with_dollars_render_in_plots_as_text(tmp_path: Path) -> None:
    from viac_bench.report.plots import plain

    store = _crafted_store(tmp_path / "r.db")
    proc = cli("leaderboard", "--store", str(store), "--plots", str(tmp_path / "plots"), "--format", "html")
    assert proc.returncode == 0, proc.stderr
    assert len(list((tmp_path / "plots").glob("*.png"))) >= 3 and "cost $5" in proc.stdout
    assert plain("a$^$b") == "a\\$^\\$b"  # shown as written, never as math


def test_step_ticks_are_short() -> None:
    from viac_bench.report.plots import steps_formatter

    label = steps_formatter()
    assert [label(x) for x in (0, 500, 2500, 20000, 12500, 100000, 3_000_000, 1_250_000)] == [
        "0",
        "500",
        "2.5k",
        "20k",
        "12.5k",
        "100k",
        "3M",
        "1.25M",
    ]


# --- the kill-at-random test --------------------------------------------------------------------------------

FIXED_START = '''
"""Pendulum whose every episode starts from the same state, for the kill-at-random test: the fresh
training episode a resumed run starts is then the episode an uninterrupted run starts at the same
(episode-aligned) step, so resumed values must equal uninterrupted ones exactly."""
import gymnasium as gym

from viac_bench.contracts import Budget, Normalizer, Suite, TaskSpec


class FixedStart(gym.Wrapper):
    def reset(self, *, seed=None, options=None):
        return self.env.reset(seed=0)


def fixed_start(spec, seed):
    return FixedStart(gym.make("Pendulum-v1", max_episode_steps=spec.horizon, disable_env_checker=True))


TASK = TaskSpec(
    family="test", name="FixedPendulum", version=1, upstream_id="Pendulum-v1", builder=fixed_start,
    horizon=200, normalizer=Normalizer(-1500.0, 0.0, "test"),
)
BUDGET = Budget(steps=2000, eval_every=200, eval_episodes=1, seeds=2, learning_starts=400)
SUITE = Suite(
    name="fixedstart", description="test", tasks=(TASK,),
    presets={"paper": BUDGET, "quick": BUDGET, "smoke": BUDGET}, presets_source="chosen here",
)
'''


def _workers(driver: int) -> list[int]:
    """The driver's worker processes (spawned children; not the resource tracker)."""
    try:
        kids = Path(f"/proc/{driver}/task/{driver}/children").read_text().split()
    except OSError:
        return []
    out = []
    for pid in map(int, kids):
        with contextlib.suppress(OSError):
            if b"spawn_main" in Path(f"/proc/{pid}/cmdline").read_bytes():
                out.append(pid)
    return out


def _progress(db: Path) -> int:
    rows = read_store(db, "SELECT MAX(progress_step) FROM runs")
    return int(rows[0][0] or 0) if rows else 0


def _evaluations(db: Path) -> dict[int, list[tuple]]:
    out: dict[int, list[tuple]] = {}
    sql = """SELECT r.seed, e.step, e.updates, e.returns, e.lengths, e.q_bias FROM evaluations e
             JOIN runs r ON r.key = e.run_key ORDER BY r.seed, e.step"""
    for seed, *row in read_store(db, sql):
        out.setdefault(seed, []).append(tuple(row))
    return out


# Twelve jobs started (an uninterrupted one, ten killed, the rerun), each spawning two workers: the
# longest test here however small its runs, so marked like the learning checks.
@pytest.mark.heavy
@pytest.mark.slow
def test_a_job_sigkilled_at_ten_random_moments_ends_as_if_never_interrupted(tmp_path: Path) -> None:
    root = make_distribution(
        tmp_path / "dist",
        "vb-fixed-start",
        "1.0",
        "[viac_bench.tasks]\nfixedstart = vb_fixed_start:SUITE\n",
        {"vb_fixed_start.py": FIXED_START},
    )
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join(filter(None, [str(root), os.environ.get("PYTHONPATH")])),
    }
    args = ["run", "--suite", "fixedstart", "--agents", "td3:hidden=16x16,batch_size=16", "--workers", "2"]
    args += ["--torch-threads", "1", "--no-probe"]

    def start(store: Path) -> subprocess.Popen:
        return subprocess.Popen(
            [str(VIAC), *args, "--store", str(store)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=env,
            start_new_session=True,
        )

    reference = tmp_path / "ref.db"
    assert start(reference).wait(timeout=600) == 0
    expected = list(range(200, 2001, 200))
    ref = _evaluations(reference)
    assert sorted(ref) == [0, 1] and all([row[0] for row in rows] == expected for rows in ref.values())

    store = tmp_path / "killed.db"
    rng = random.Random(17)
    moments: list[str] = []
    while len(moments) < 10:
        p = start(store)
        try:
            if rng.random() < 0.2:  # while it starts: planning, spawning, replaying a checkpoint
                time.sleep(rng.uniform(0.0, 3.0))
            else:  # mid-run: once the store shows some progress, then a moment later
                target = min(_progress(store) + rng.randrange(0, 300, 50), 1400)  # 2000: done
                with contextlib.suppress(AssertionError):
                    _wait(lambda t=target, p=p: _progress(store) >= t or p.poll() is not None, timeout=90)
                time.sleep(rng.uniform(0.0, 0.4))
            assert p.poll() is None, "the job ended before it was killed"
            what = rng.choice(["driver", "worker", "both"])
            workers = _workers(p.pid)
            if what == "worker" and workers:  # the driver retries it; then the group goes at a later moment
                os.kill(rng.choice(workers), signal.SIGKILL)
                moments.append(f"worker at {_progress(store)}")
                time.sleep(rng.uniform(0.5, 2.0))
                what = "both"
            os.kill(p.pid, signal.SIGKILL) if what == "driver" else os.killpg(p.pid, signal.SIGKILL)
            moments.append(f"{what} at {_progress(store)}")
        finally:
            _kill_group(p)
            _wait(lambda p=p: not _workers(p.pid), timeout=30)
    print("killed:", "; ".join(moments))

    assert start(store).wait(timeout=600) == 0
    with Store(store, read_only=True) as s:
        assert {r.status for r in s.runs()} == {"completed"} and s.integrity_check() == "ok"
        assert all(c.complete for c in s.coverage().values())
        assert all([m for m, _ in s.train_metrics(r.key)] == [1000, 2000] for r in s.runs())
    assert _evaluations(store) == ref  # every step once, each value as in the uninterrupted run
