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
from collections.abc import Callable
from dataclasses import dataclass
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


def _status(store: Path) -> dict[str, tuple[str, bool]]:
    """Task name -> the status of its run and whether it started, read without a journal."""
    if not store.exists():
        return {}
    try:
        db = sqlite3.connect(f"file:{store}?mode=ro", uri=True)
        try:
            rows = db.execute("SELECT task_id, status, started_at FROM runs").fetchall()
        finally:
            db.close()
    except sqlite3.Error:  # not made yet
        return {}
    return {
        task.split("/")[1].rsplit("-", 1)[0]: (status, started is not None) for task, status, started in rows
    }


ENDED = ("completed", "failed", "interrupted")


def _popen(env: dict[str, str], store: Path, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        # args override SHORT; each run has a checkpoint folder of its own, beside its store
        [
            str(VIAC),
            "run",
            "--suite",
            "faulty",
            *SHORT,
            *args,
            "--store",
            str(store),
            "--checkpoint-dir",
            str(store.with_suffix(".checkpoints")),
        ],
        cwd=store.parent,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**env, "OMP_WAIT_POLICY": "PASSIVE"},
    )


def _wait(
    proc: subprocess.Popen[str],
    store: Path,
    predicate: Callable[[dict[str, tuple[str, bool]]], bool],
    what: str,
) -> None:
    """Until `predicate` holds for the store's runs (`_status`) while `proc` runs."""
    deadline = time.monotonic() + 240
    while not predicate(status := _status(store)):
        assert proc.poll() is None, f"the run ended before {what}: {proc.communicate()}"
        assert time.monotonic() < deadline, f"timed out waiting for {what}: {status}"
        time.sleep(0.1)


@dataclass
class Ran:
    """One `viac-bench run` of the fixture: its exit status and output, and its store's runs."""

    returncode: int
    stdout: str
    stderr: str
    runs: dict[str, tuple[str, str, str | None, int | None]]

    def no_traceback(self) -> None:
        out = self.stdout + self.stderr
        assert "Traceback" not in out and "worker died" not in out and "attempt 2" not in out, out
        assert all(line.startswith("viac-bench: ") for line in self.stderr.splitlines() if line.strip())


@pytest.fixture(scope="module")
def ran(env: dict[str, str], tmp_path_factory: pytest.TempPathFactory) -> dict[str, Ran]:
    """Two `viac-bench run`s at once (their start-up costs overlap):
    - "envs": every env fault beside the healthy `Endless`; `Hangs` holds its worker until a second Ctrl-C
      to the driver, sent once every other run has ended, aborts the plan;
    - "agents": the faulty agents and the clashing `viac-bench-faulty/td3` beside the built-in td3 on
      `Endless`, learning from step 300."""
    folder = tmp_path_factory.mktemp("runs")
    stores = {"envs": folder / "envs.db", "agents": folder / "agents.db"}
    names = ("nan-actions", "raising-update", "viac-bench-faulty/td3", "td3")
    agents = [f"{a}:hidden=32x32,batch_size=32" for a in names]
    procs = {
        "envs": _popen(env, stores["envs"], "--tasks", "Hangs", *ENDING, "--agents", SMALL_TD3),
        "agents": _popen(
            env, stores["agents"], "--tasks", "Endless", "--agents", *agents, "--learning-starts", "300"
        ),
    }
    try:
        _wait(
            procs["envs"],
            stores["envs"],
            lambda runs: all(runs.get(t, ("",))[0] in ENDED for t in ENDING),
            "the runs to end",
        )
        _wait(procs["envs"], stores["envs"], lambda runs: runs["Hangs"][1], "Hangs to start")
        time.sleep(1.5)  # its env is 50 steps of random actions from its hang
        procs["envs"].send_signal(signal.SIGINT)  # asks the runs to stop: Hangs never hears it
        time.sleep(0.5)
        procs["envs"].send_signal(signal.SIGINT)  # aborts
        out = {name: proc.communicate(timeout=120) for name, proc in procs.items()}
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return {name: Ran(procs[name].returncode, *out[name], _runs(stores[name])) for name in procs}


@pytest.fixture(scope="module")
def envs(ran: dict[str, Ran]) -> Ran:
    run = ran["envs"]
    return Ran(run.returncode, run.stdout, run.stderr, {k.split()[0]: v for k, v in run.runs.items()})


def _line_of(module: str, text: str) -> int:
    """The line of the faulty plugin's `module` that holds `text` (once)."""
    source = (Path(__file__).parent / "plugins/viac-bench-faulty/viac_bench_faulty" / module).read_text()
    (line,) = [i for i, code in enumerate(source.splitlines(), 1) if text in code]
    return line


def test_env_faults_each_fail_their_run_in_one_line_and_the_rest_of_the_plan_runs(envs: Ran) -> None:
    envs.no_traceback()
    expected = {
        "BuildFails": "RuntimeError: the simulator's license server is unreachable",
        "StepRaises": "RuntimeError: PhysicsError: simulation unstable at step 50",
        "NanObservation": "is nan",
        "NanReward": "is nan",
        "WrongShape": "wrong shape",
    }
    for task, needle in expected.items():
        status, error, _ = envs.runs[task]
        assert status == "failed" and needle in (error or ""), (task, envs.runs[task])
        assert len((error or "").splitlines()) == 1
        assert f"failed faulty/{task}-v1" in envs.stdout
    # a plugin's own exception names the line that raised it; the runner's checks are their own message
    line = _line_of("envs.py", 'raise RuntimeError(f"PhysicsError')
    assert envs.runs["StepRaises"][1].endswith(f"(raised at envs.py:{line}, in step)"), envs.runs[
        "StepRaises"
    ]
    assert "raised at" not in (envs.runs["NanReward"][1] or "")
    assert envs.runs["Endless"][0] == "completed", envs.runs["Endless"]  # the horizon ends its episodes


def test_out_of_memory_under_an_address_space_limit_names_the_limit_and_is_not_retried(envs: Ran) -> None:
    """The env sets the worker's RLIMIT_AS just above its use and fills it: the error path itself once ran
    out of memory (a traceback, then two retries of a failure certain to repeat)."""
    status, error, step = envs.runs["OutOfMemory"]
    assert status == "failed" and step == 49, envs.runs["OutOfMemory"]
    assert error is not None and error.startswith(
        "the machine's limit: out of memory under the process's address space limit (ulimit -v "
    ), error
    # The env's own message where Python could still raise it: with the address space full to its last bytes,
    # raising can itself fail to allocate a traceback entry (about 2 runs in 10 here), and Python then raises
    # its preallocated, message-less MemoryError instead, as it would for a real allocation failure.
    assert error.endswith(
        ("(MemoryError: the simulator could not allocate its contact buffer)", "(MemoryError)")
    )
    assert envs.stdout.count("OutOfMemory") == 1, envs.stdout  # its one line


def test_a_keyboard_interrupt_in_an_env_step_interrupts_that_run_only(envs: Ran) -> None:
    """Not a fault, not retried, no traceback: the run is kept interrupted, resumable from its checkpoint."""
    assert envs.runs["Interrupts"] == (
        "interrupted",
        "interrupted in its worker (KeyboardInterrupt at step 49)",
        49,
    )
    assert (
        envs.stdout.count("faulty/Interrupts-v1") == 1 and "interrupted faulty/Interrupts-v1" in envs.stdout
    )


def test_a_hanging_env_is_left_by_a_second_ctrl_c_in_one_line(envs: Ran) -> None:
    assert envs.returncode == 130, envs.stdout + envs.stderr
    (line,) = [line for line in envs.stderr.splitlines() if line.startswith("viac-bench: error:")]
    assert "aborted (asked twice to stop): 1 active job(s) ended at once" in line, line
    assert envs.runs["Hangs"][0] == "interrupted"  # resumable


def test_faulty_agents_fail_alone_and_a_clashing_name_keeps_the_builtin(ran: dict[str, Ran]) -> None:
    agents = ran["agents"]
    agents.no_traceback()
    assert agents.returncode == 1 and "summary: 1 completed, 3 failed" in agents.stdout, agents.stdout
    (warning,) = agents.stderr.splitlines()
    assert "'td3' of viac-bench-faulty 0.1.0" in warning and "is refused" in warning
    runs = {name.split()[1].split(":")[0]: run for name, run in agents.runs.items()}
    assert runs["td3"][0] == "completed", runs  # the built-in td3, not the clashing one (its actions are NaN)
    assert runs["nan-actions"][:2] == ("failed", "DivergedError: evaluation return is nan (step 200)")
    assert runs["viac-bench-faulty/td3"][:2] == runs["nan-actions"][:2]
    status, error, step = runs["raising-update"]
    assert (status, step) == ("failed", 301)  # at its first update
    assert error == "RuntimeError: CUBLAS_STATUS_EXECUTION_FAILED when calling cublasSgemm" + (
        f" (raised at learners.py:{_line_of('learners.py', 'raise RuntimeError')}, in update)"
    )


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
