"""The runner end to end with real worker processes, real envs, real SQLite: plan, store, skip, force,
failure isolation, checkpoints and resume after SIGKILL and Ctrl-C, and bad input."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import signal
import sqlite3
import subprocess
import time
from pathlib import Path

import pytest
from conftest import cli
from faulty_envs import exploding, faulty_task, nan_reward
from run_helpers import (
    EXECUTORS,
    PENDULUM,
    RUN_ARGS,
    TINY,
    cli_batch,
    eval_steps,
    popen_run,
    refused_in_one_batch,
)
from run_helpers import drive_into_store as _drive
from run_helpers import specs as _specs

from viac_bench.contracts import Budget
from viac_bench.core import agentspec, registry
from viac_bench.results.store import SCHEMA_VERSION, Store
from viac_bench.run.plan import run_key


def test_run_keys_are_stable_and_distinct() -> None:
    a = _specs([PENDULUM], ("td3", "td3+expectile"), (0, 1))
    assert len({s.key for s in a}) == 4
    again = _specs([PENDULUM], ("td3+expectile", "td3"), (1, 0))
    assert {s.key for s in a} == {s.key for s in again}
    cfg = agentspec.parse("td3").resolved()
    assert run_key(PENDULUM, "td3", cfg, 0, TINY) == run_key(
        PENDULUM, "td3", cfg, 0, dataclasses.replace(TINY, seeds=9)
    )
    assert run_key(PENDULUM, "td3", cfg, 0, TINY) != run_key(
        PENDULUM, "td3", cfg, 0, dataclasses.replace(TINY, steps=601)
    )


#: td3 and sac with small networks: what the end-to-end tests check does not depend on their size, and the
#: updates of the default ones would be most of a test's time.
SMALL = ("td3:hidden=16x16,batch_size=16", "sac:hidden=16x16,batch_size=16")


@pytest.mark.slow
def test_eight_runs_on_two_workers_store_every_evaluation(tmp_path: Path) -> None:
    tasks = [PENDULUM, registry.get_task("classic/MountainCarContinuous-v1")]
    specs = _specs(tasks, SMALL, (0, 1))
    summary, runs, evals, integrity = _drive(tmp_path, specs)
    assert summary.ok and len(summary.completed) == 8
    assert integrity == "ok"
    assert all(r.status == "completed" and r.progress_step == TINY.steps for r in runs)
    by_run: dict[str, list[int]] = {}
    for e in evals:
        by_run.setdefault(e["run_key"], []).append(e["step"])
    assert by_run == {s.key: [300, 600] for s in specs}
    assert all(r.provenance["packages"]["torch"] and r.provenance["torch_threads"] == 1 for r in runs)
    import torch

    here = "cuda" if torch.cuda.is_available() else "cpu"  # RunOptions.device None: auto, resolved per worker
    assert all(r.provenance["device"] == here and r.provenance["malloc"] for r in runs)
    assert not list((tmp_path / "ckpt").glob("*.pt"))  # completed runs drop their checkpoints

    # A second drive skips everything; --force reruns one and replaces (not duplicates) its rows.
    summary, _, evals2, _ = _drive(tmp_path, specs)
    assert len(summary.skipped) == 8 and not summary.completed and evals2 == evals
    summary, _, evals3, _ = _drive(tmp_path, specs[:1], force=True)
    assert summary.completed == [specs[0].key]
    assert len(evals3) == len(evals)


FAULTS = {"Exploding": exploding, "NanReward": nan_reward}


@pytest.fixture(scope="module")
def failing_drive(tmp_path_factory: pytest.TempPathFactory):
    """One drive of both faulty tasks beside a good one (two workers): every case below reads it."""
    budget = Budget(steps=1200, eval_every=600, eval_episodes=1, seeds=1, learning_starts=200)
    tasks = [faulty_task(builder, name) for name, builder in FAULTS.items()]
    specs = _specs([*tasks, PENDULUM], SMALL[:1], (0,), budget)
    return _drive(tmp_path_factory.mktemp("failing"), specs)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "error", "step"),
    [("Exploding", "RuntimeError: PhysicsError: simulation unstable", 299), ("NanReward", "is nan", 600)],
)
def test_a_failing_run_is_marked_with_its_error_and_step_and_the_others_go_on(
    failing_drive, name, error, step
):
    summary, runs, evals, _ = failing_drive
    status = {r.task_id: r for r in runs}
    assert status["classic/Pendulum-v1"].status == "completed"
    failed = status[f"test/{name}-v1"]
    assert failed.status == "failed" and error in failed.error and failed.error_step == step, failed
    assert summary.failed and not summary.ok


@pytest.mark.slow
@pytest.mark.parametrize("executor", EXECUTORS)
def test_ctrl_c_checkpoints_marks_interrupted_and_resumes(tmp_path: Path, executor: str) -> None:
    """Ctrl-C: the active run checkpoints and ends interrupted, a run that never started stays pending, the
    summary counts both, and the exit status is the shell's for SIGINT (130); the next run resumes both."""
    store = tmp_path / "r.db"
    # Training from step 1000 keeps the run busy for a while after its first checkpoint (step 200): with
    # random actions only, the run can end before the Ctrl-C reaches it (seen on a loaded machine). A small
    # td3 is enough for that, and its updates are fast. Locally, two seeds apart on one worker: the second
    # waits for the first (Ray would start both).
    learning: tuple[str, ...] = ("--agents", "td3:hidden=32x32,batch_size=32", "--learning-starts", "1000")
    seeds = 2 if executor == "local" else 1
    learning += ("--seeds", str(seeds), "--vectorize-seeds", "1")
    p = popen_run(store, *learning, "--executor", executor)
    deadline = time.time() + 120
    while time.time() < deadline and not list((tmp_path / "checkpoints").glob("*.pt")):
        time.sleep(0.05)  # wait until a run has checkpointed once, then Ctrl-C
    os.killpg(p.pid, signal.SIGINT)
    out, _ = p.communicate(timeout=120)
    assert p.returncode == 130, out
    assert "interrupted" in out and "resumes at the next" in out
    with Store(store) as s:
        runs = sorted(s.runs(), key=lambda r: r.seed)
        done = [e["step"] for e in s.evaluations() if e["seed"] == 0]
    assert runs[0].status == "interrupted" and runs[0].error == "stopped by the user", runs[
        0
    ]  # not abandoned
    if executor == "local":  # one worker: the second seed never started, and says so
        assert runs[1].status == "pending" and runs[1].attempts == 0, runs[1]
        assert "1 not started" in out and "still pending" in out, out
    assert list((tmp_path / "checkpoints").glob("*.pt"))
    proc = cli("run", *RUN_ARGS, *learning, "--store", str(store))
    assert proc.returncode == 0, proc.stdout
    with Store(store) as s:
        assert [r.status for r in s.runs()] == ["completed"] * seeds
        steps = [e["step"] for e in s.evaluations() if e["seed"] == 0]
    assert steps == list(range(200, 2001, 200)) and steps[: len(done)] == done


@pytest.mark.slow
def test_ctrl_c_stops_a_slow_run_within_seconds_between_its_records(tmp_path: Path) -> None:
    """A run whose records are far apart in time (td3's 256-wide networks on a thread or two: some tens of
    env steps a second, a training record every 1000 steps) gets a real SIGINT between two records: it
    checkpoints at the step it reached and the driver exits in seconds (it waited for the next record, tens
    of seconds, before), the run interrupted at that step and resumable from it."""
    import re
    import threading

    store = tmp_path / "r.db"
    slow = ("--steps", "4000", "--eval-every", "2000", "--log-every", "0.5")  # td3 at its own width
    p = popen_run(store, *slow, "--learning-starts", "100")
    lines: list[str] = []
    assert p.stdout is not None
    reader = threading.Thread(target=lambda: lines.extend(p.stdout or ()), daemon=True)
    reader.start()
    step = re.compile(r"seed 0: (\d+)/4000 steps")
    deadline = time.time() + 120
    shown = 0
    while time.time() < deadline and shown <= 150:  # updating (from step 100), between two records
        shown = max([int(m.group(1)) for m in map(step.search, list(lines)) if m], default=0)
        time.sleep(0.05)
    os.killpg(p.pid, signal.SIGINT)
    sent = time.monotonic()
    p.wait(timeout=120)
    took = time.monotonic() - sent
    reader.join(timeout=10)
    out = "".join(lines)
    assert p.returncode == 130, out
    assert took < 10, f"{took:.1f} s from SIGINT to exit\n{out}"
    with Store(store) as s:
        [run] = s.runs()
    assert run.status == "interrupted" and run.error == "stopped by the user", run
    assert shown <= run.error_step < 1000, (shown, run)  # where it was, not at its next record
    print(f"SIGINT to exit: {took:.2f} s (stopped at step {run.error_step})")


BAD_FLAGS = [
    (["--suite", "clasic"], "unknown suite 'clasic'"),
    (["--suite", "classic", "--tasks", "Pendlum"], "did you mean: Pendulum"),
    (["--suite", "classic", "--agents", "td4"], "td4"),
    (["--suite", "classic", "--agents", "td3+expectile:tau=1.5"], "tau"),
    (["--suite", "classic", "--seed-list", "0,-1"], "seeds must be >= 0, got -1"),
    (["--suite", "classic", "--seeds", "0"], "--seeds must be > 0"),
    (["--suite", "classic", "--steps", "0"], "--steps must be > 0, got 0"),
    (["--suite", "classic", "--eval-episodes", "0"], "--eval-episodes must be > 0"),
    (["--suite", "classic", "--learning-starts", "-1"], "--learning-starts must be >= 0, got -1"),
    (["--suite", "classic", "--workers", "0"], "--workers must be >= 1"),
    (["--suite", "classic", "--preset", "huge"], "invalid choice: 'huge'"),
]


@pytest.fixture(scope="module")
def bad_flag_runs(tmp_path_factory: pytest.TempPathFactory) -> list[tuple[Path, subprocess.CompletedProcess]]:
    """Every case below, refused in one subprocess (`cli_batch`), each with a store path of its own."""
    folder = tmp_path_factory.mktemp("bad-flags")
    return refused_in_one_batch(folder, [["run", *args] for args, _ in BAD_FLAGS])


@pytest.mark.slow
@pytest.mark.parametrize(("args", "needle"), BAD_FLAGS)
def test_bad_flags_are_one_line_exit_2_and_touch_nothing(
    bad_flag_runs: list[tuple[Path, subprocess.CompletedProcess]], args: list[str], needle: str
) -> None:
    store, proc = bad_flag_runs[BAD_FLAGS.index((args, needle))]
    assert proc.returncode == 2 and needle in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr
    assert not store.exists()


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.slow
def test_bad_stores_are_refused_and_left_untouched(tmp_path: Path) -> None:
    notes = tmp_path / "notes.db"
    notes.write_text("not a database")
    newer = tmp_path / "newer.db"
    Store(newer).close()
    con = sqlite3.connect(newer)
    con.execute(f"PRAGMA user_version={SCHEMA_VERSION + 5}")
    con.close()
    blocker = tmp_path / "file"
    blocker.write_text("x")
    cases = [
        (notes, "is not a SQLite store"),
        (newer, "newer than this viac-bench reads"),
        (blocker / "r.db", "cannot create the store's folder"),
    ]
    before = [_digest(path) if path.exists() else None for path, _ in cases]
    procs = cli_batch(
        [["run", "--suite", "classic", "--preset", "smoke", "--store", str(p)] for p, _ in cases]
    )
    for (path, needle), proc, digest in zip(cases, procs, before, strict=True):
        assert proc.returncode == 2 and needle in proc.stderr, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1
        assert (_digest(path) if path.exists() else None) == digest


@pytest.mark.slow
def test_a_second_driver_on_the_same_store_is_refused(tmp_path: Path) -> None:
    store = tmp_path / "r.db"
    p = popen_run(store, "--steps", "50000")  # still running when the second driver tries (killed below)
    try:
        deadline = time.time() + 120
        while time.time() < deadline and not eval_steps(store):
            time.sleep(0.1)
        proc = cli("run", *RUN_ARGS, "--store", str(store))
        assert proc.returncode == 2 and f"another viac-bench run (pid {p.pid})" in proc.stderr, proc.stderr
    finally:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()


@pytest.mark.slow
def test_results_json_after_a_real_run(tmp_path: Path) -> None:
    store = tmp_path / "r.db"
    args = [a if a != "2000" else "400" for a in RUN_ARGS]
    assert cli("run", *args, "--store", str(store)).returncode == 0
    rows = json.loads(cli("results", "--store", str(store), "--format", "json").stdout)
    assert [r["step"] for r in rows] == [200, 400]
    assert (
        rows[0]["task"] == "classic/Pendulum-v1"
        and rows[0]["agent"] == "td3"
        and rows[0]["q_bias"] is not None
    )
