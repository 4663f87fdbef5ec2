"""Worker processes of the local executor: forked from a forkserver, each with the driver's environment as it
is when the worker starts, and `run_isolated` for plugin code that runs outside a run (the timing probe)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from viac_bench.contracts import Deferred, UsageError
from viac_bench.run.executors.local import run_isolated


def _getenv(name: str) -> str | None:
    return os.environ.get(name)


def _raise() -> None:
    raise ValueError("a bad value\nand a second line")


def test_a_function_runs_in_its_own_process_and_its_result_comes_back() -> None:
    assert run_isolated(os.getpid) != os.getpid()
    assert run_isolated(divmod, 7, 3) == (2, 1)


def test_the_process_sees_the_drivers_environment_as_it_is_when_it_starts(monkeypatch) -> None:
    run_isolated(os.getpid)  # the forkserver (where there is one) is running from here on
    monkeypatch.setenv("VIAC_BENCH_TEST_VALUE", "set after the server started")
    assert run_isolated(_getenv, "VIAC_BENCH_TEST_VALUE") == "set after the server started"
    monkeypatch.delenv("VIAC_BENCH_TEST_VALUE")
    assert run_isolated(_getenv, "VIAC_BENCH_TEST_VALUE") is None


def test_a_failure_there_is_one_line_here() -> None:
    # the first line of its message, and where it was raised (an exception of no error of viac-bench's own)
    with pytest.raises(
        RuntimeError, match=r"^ValueError: a bad value \(raised at test_isolated\.py:\d+, in _raise\)$"
    ):
        run_isolated(_raise)
    with pytest.raises(RuntimeError, match=r"its process died \(exit code 3\)"):
        run_isolated(os._exit, 3)


def test_a_deferred_builder_declares_capabilities_without_importing_its_target() -> None:
    lazy = Deferred("no_such_module_anywhere:Agent", supports_seed_axis=True, seed_axis_note="n/a")
    assert lazy.supports_seed_axis and not lazy.supports_device and not lazy.learns_team
    with pytest.raises(ModuleNotFoundError, match="no_such_module_anywhere"):
        lazy(3, 1)
    assert Deferred("collections:OrderedDict")(a=1) == {"a": 1}
    with pytest.raises(UsageError, match=r"Deferred\('collections'\): the target is written"):
        Deferred("collections")


DRIVER = """
import sys
from viac_bench.cli.main import main
try:
    main(sys.argv[1:])
except SystemExit as exc:
    code = exc.code
else:
    code = 0
print("TORCH-IN-DRIVER" if "torch" in sys.modules else "NO-TORCH-IN-DRIVER", code)
"""


@pytest.mark.slow
def test_the_driver_never_imports_torch(tmp_path) -> None:
    """Listing, parsing, planning, probing and running agents: torch is imported only in the workers (it
    costs a command about two seconds of CPU)."""
    run = [
        *("run", "--suite", "classic", "--tasks", "Pendulum", "--agents", "td3:hidden=16x16,batch_size=16"),
        *("sac:hidden=16x16,batch_size=16+expectile", "--seeds", "1", "--steps", "200"),
        *("--learning-starts", "100", "--eval-every", "200", "--eval-episodes", "1", "--workers", "1"),
    ]
    commands = [
        ["agent", "td7+bon:n=4"],
        ["agent", "vi-td7"],
        ["run", "--suite", "classic", "--agents", "td3", "--steps", "10", "--store", str(tmp_path / "x.db")],
        [*run, "--store", str(tmp_path / "r.db")],  # with the timing probe
    ]
    for args in commands:
        proc = subprocess.run(
            [sys.executable, "-c", DRIVER, *args], capture_output=True, text=True, cwd=tmp_path, timeout=300
        )
        last = proc.stdout.strip().splitlines()[-1]
        assert last.startswith("NO-TORCH-IN-DRIVER"), (args, proc.stdout[-2000:], proc.stderr[-2000:])
    assert "1 completed" not in proc.stdout and "2 completed" in proc.stdout, proc.stdout
