"""Every fault a third-party plugin can bring, with the misbehaving-plugin fixture viac-bench-faulty
(tests/plugins/viac-bench-faulty) installed by pip into a folder of its own, on the path of real
`viac-bench` processes: its envs fail to build, raise, interrupt, run out of memory under an address space
limit, return NaN or wrong shapes, break their declared bounds, hang or never end; its agents act NaN or
raise in their update; it claims the built-in `td3`; one of its suites fails to import.

Each fault is isolated to its own run, said in one line (never a traceback) and never retried; the rest of
the plan runs. Several faults share one `viac-bench run` to keep the time small.
"""

from __future__ import annotations

import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import REPO, cli

from viac_bench.testing import ConformanceError, check_task

FIXTURE = REPO / "tests" / "plugins" / "viac-bench-faulty"
VIAC = Path(sys.executable).with_name("viac-bench")

#: A short run: 400 steps, evaluations at 200 and 400, learning from step 399 (the envs misbehave at 50).
SHORT = ["--seeds", "1", "--steps", "400", "--eval-every", "200", "--eval-episodes", "1"]
SHORT += ["--learning-starts", "399", "--workers", "2", "--no-probe", "--torch-threads", "1"]
SMALL_TD3 = "td3:hidden=32x32,batch_size=32"

#: The `faulty` tasks whose faults end a run by themselves, and the healthy one that must complete beside
#: them (`Endless`: its env never truncates, the declared horizon ends its episodes).
ENDING = ["BuildFails", "StepRaises", "Interrupts", "OutOfMemory", "NanObservation", "NanReward"]
ENDING += ["WrongShape", "Endless"]


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """viac-bench-faulty installed by pip (from a copy: a build writes into its source folder)."""
    root = tmp_path_factory.mktemp("faulty")
    source = root / "source"
    shutil.copytree(FIXTURE, source, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    pip = [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--no-index"]
    proc = subprocess.run(
        [*pip, "--target", str(root / "site"), str(source)], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert (root / "site" / "viac_bench_faulty-0.1.0.dist-info" / "entry_points.txt").is_file()
    return root / "site"


@pytest.fixture(scope="module")
def env(site: Path) -> dict[str, str]:
    return {
        **os.environ,
        "PYTHONPATH": os.pathsep.join(filter(None, [str(site), os.environ.get("PYTHONPATH")])),
    }


def _runs(store: Path) -> dict[str, tuple[str, str, str | None, int | None]]:
    """'TASK AGENT' -> (status, error, error step) of each run in the store, read with plain SQLite."""
    db = sqlite3.connect(store)
    rows = db.execute("SELECT task_id, agent, status, error, error_step FROM runs").fetchall()
    db.close()
    return {
        f"{task.split('/')[1].rsplit('-', 1)[0]} {agent}": (status, error, step)
        for task, agent, status, error, step in rows
    }


def _no_traceback(proc: subprocess.CompletedProcess[str]) -> None:
    out = proc.stdout + proc.stderr
    assert "Traceback" not in out and "worker died" not in out and "attempt 2" not in out, out


@pytest.fixture(scope="module")
def env_faults(env: dict[str, str], tmp_path_factory: pytest.TempPathFactory):
    """One `viac-bench run` of every env fault that ends a run, beside the healthy `Endless`."""
    store = tmp_path_factory.mktemp("env-faults") / "r.db"
    proc = cli(
        "run",
        "--suite",
        "faulty",
        "--tasks",
        *ENDING,
        "--agents",
        SMALL_TD3,
        *SHORT,
        "--store",
        str(store),
        env=env,
    )
    return proc, {name.split()[0]: run for name, run in _runs(store).items()}


def test_env_faults_each_fail_their_run_in_one_line_and_the_rest_of_the_plan_runs(env_faults) -> None:
    proc, runs = env_faults
    _no_traceback(proc)
    assert proc.returncode == 1 and "summary: 1 completed, 6 failed, 1 interrupted" in proc.stdout, (
        proc.stdout
    )
    expected = {
        "BuildFails": "RuntimeError: the simulator's license server is unreachable",
        "StepRaises": "RuntimeError: PhysicsError: simulation unstable at step 50",
        "NanObservation": "is nan",
        "NanReward": "is nan",
        "WrongShape": "wrong shape",
    }
    for task, needle in expected.items():
        status, error, _ = runs[task]
        assert status == "failed" and needle in (error or ""), (task, runs[task])
        assert len((error or "").splitlines()) == 1
    assert runs["Endless"][0] == "completed", runs["Endless"]


def test_out_of_memory_under_an_address_space_limit_names_the_limit_and_is_not_retried(env_faults) -> None:
    """The env sets the worker's RLIMIT_AS just above its use and fills it: the error path itself once ran
    out of memory (a traceback, then two retries of a failure certain to repeat)."""
    proc, runs = env_faults
    status, error, step = runs["OutOfMemory"]
    assert status == "failed" and step == 49, runs["OutOfMemory"]
    assert error is not None and error.startswith(
        "the machine's limit: out of memory under the process's address space limit (ulimit -v "
    ), error
    assert "MemoryError: the simulator could not allocate its contact buffer" in error
    assert proc.stdout.count("OutOfMemory") == 2  # its one failed line, and the summary's


def test_a_keyboard_interrupt_in_an_env_step_interrupts_that_run_only(env_faults) -> None:
    """Not a fault, not retried, no traceback: the run is kept interrupted, resumable from its checkpoint."""
    proc, runs = env_faults
    status, error, step = runs["Interrupts"]
    assert (status, error, step) == (
        "interrupted",
        "interrupted in its worker (KeyboardInterrupt at step 49)",
        49,
    )
    assert "interrupted faulty/Interrupts-v1" in proc.stdout


def test_faulty_agents_fail_alone_and_a_clashing_name_keeps_the_builtin(
    env: dict[str, str], tmp_path: Path
) -> None:
    store = tmp_path / "r.db"
    agents = [
        f"{a}:hidden=32x32,batch_size=32"
        for a in ("nan-actions", "raising-update", "viac-bench-faulty/td3", "td3")
    ]
    proc = cli(
        "run",
        "--suite",
        "faulty",
        "--tasks",
        "Endless",
        "--agents",
        *agents,
        *SHORT,
        "--learning-starts",
        "300",
        "--store",
        str(store),
        env=env,
    )
    _no_traceback(proc)
    warnings = [line for line in proc.stderr.splitlines() if "warning" in line]
    assert (
        len(warnings) == 1
        and "'td3' of viac-bench-faulty 0.1.0" in warnings[0]
        and "is refused" in warnings[0]
    )
    runs = {name.split()[1].split(":")[0]: run for name, run in _runs(store).items()}
    assert runs["td3"][0] == "completed", runs  # the built-in td3, not the clashing one (its actions are NaN)
    assert runs["nan-actions"][:2] == ("failed", "DivergedError: evaluation return is nan (step 200)")
    assert runs["viac-bench-faulty/td3"][:2] == runs["nan-actions"][:2]
    assert runs["raising-update"][:2] == (
        "failed",
        "RuntimeError: CUBLAS_STATUS_EXECUTION_FAILED when calling cublasSgemm",
    )
    assert runs["raising-update"][2] == 301  # its first update


def test_a_suite_that_fails_to_import_is_named_with_its_package(env: dict[str, str], tmp_path: Path) -> None:
    listing = cli("list", "suites", env=env)
    assert listing.returncode == 0 and "Traceback" not in listing.stdout + listing.stderr
    line = (
        "suite 'faulty-broken' from viac-bench-faulty 0.1.0 (viac_bench_faulty.broken:SUITE) failed to load: "
        "ModuleNotFoundError: No module named 'viac_bench_faulty_undeclared_dependency'"
    )
    assert line in listing.stdout and line in listing.stderr
    run = cli("run", "--suite", "faulty-broken", "--store", str(tmp_path / "r.db"), env=env)
    assert run.returncode == 2 and run.stderr.strip().splitlines() == [f"viac-bench: error: {line}"]
    assert not (tmp_path / "r.db").exists()


def test_a_hanging_env_is_left_by_a_second_ctrl_c_in_one_line(env: dict[str, str], tmp_path: Path) -> None:
    store = tmp_path / "r.db"
    proc = subprocess.Popen(
        [
            str(VIAC),
            "run",
            "--suite",
            "faulty",
            "--tasks",
            "Hangs",
            "--agents",
            SMALL_TD3,
            *SHORT,
            "--store",
            str(store),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**env, "OMP_WAIT_POLICY": "PASSIVE"},
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not _started(store):
            time.sleep(0.1)
        time.sleep(2.0)  # its env is 50 steps of random actions from its hang
        proc.send_signal(signal.SIGINT)
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130 and "Traceback" not in out + err, out + err
    assert [line for line in err.splitlines() if line.strip()] == [
        line for line in err.splitlines() if line.startswith("viac-bench: ")
    ]
    assert "aborted (asked twice to stop)" in err
    ((status, *_),) = _runs(store).values()
    assert status == "interrupted"  # resumable


def _started(store: Path) -> bool:
    """Whether the store's run has started (its worker built the env and the agent)."""
    if not store.exists():
        return False
    try:
        db = sqlite3.connect(f"file:{store}?mode=ro", uri=True)
        try:
            return bool(db.execute("SELECT 1 FROM runs WHERE started_at IS NOT NULL").fetchall())
        finally:
            db.close()
    except sqlite3.Error:
        return False


def test_check_task_names_an_observation_outside_its_declared_bounds(
    site: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The plugin's env declares [-1, 1] where Pendulum's angular velocity reaches 8."""
    monkeypatch.syspath_prepend(str(site))
    from viac_bench_faulty.envs import faulty_task

    with pytest.raises(ConformanceError) as caught:
        check_task(faulty_task("OutOfBounds", "out-of-bounds"))
    message = str(caught.value)
    assert message.startswith("task faulty/OutOfBounds-v1 breaks the task interface:"), message
    (line,) = [p for p in message.splitlines() if "outside its declared bounds" in p]
    assert "observation[2] = " in line and "[-1.0, 1.0]" in line, line
    check_task(faulty_task("Endless", "endless"), horizon=False)  # the same env within its bounds passes
