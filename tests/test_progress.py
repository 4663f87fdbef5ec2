"""The ETA probe: jobs as they will run (single runs and groups of batched seeds), placed on the workers."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from conftest import cli

from viac_bench.core import agentspec, registry
from viac_bench.run import plan
from viac_bench.run.progress import _timed, makespan, probe_eta, progress_columns


def test_makespan_places_the_longest_jobs_first_on_the_least_loaded_worker() -> None:
    # 5 -> w0, 4 -> w1, 3 -> w1 (4 < 5), 3 -> w0 (5 < 7), 1 -> w0 or w1 (8 = 7 + 1): busiest 8
    assert makespan([3, 5, 1, 4, 3], 2) == 8
    assert makespan([3, 5, 1, 4, 3], 1) == 16
    assert makespan([3, 5], 4) == 5  # more workers than jobs: the longest job
    assert makespan([], 2) == 0


def test_the_probe_times_a_slow_call_a_few_times_and_a_fast_one_as_often_as_asked() -> None:
    calls: list[float] = []

    def slow() -> None:
        calls.append(0.0)
        time.sleep(0.15)

    assert _timed(slow, least=2, most=10, budget_s=0.2) >= 0.15
    assert len(calls) == 2  # the budget was spent after the second call, and 2 is the least
    calls.clear()
    assert _timed(lambda: calls.append(0.0), least=2, most=10, budget_s=60) >= 0
    assert len(calls) == 10


def test_the_probe_times_groups_of_seeds_as_they_will_run(tmp_path: Path) -> None:
    task = registry.get_task("Pendulum", "classic")
    budget = registry.get_suite("classic").presets["smoke"]
    specs = plan.grid("classic", [task], [agentspec.parse("td3")], [0, 1, 2], lambda t: budget)
    jobs = plan.group_seeds(specs, 3, tmp_path)
    assert len(jobs) == 1 and isinstance(jobs[0], plan.RunGroup)
    assert probe_eta(jobs, 1, 1).endswith("(timing probe)")


@pytest.mark.slow
@pytest.mark.parametrize("vectorize", ["1", "2"])
def test_the_plan_line_has_an_eta_batched_or_not(tmp_path: Path, vectorize: str) -> None:
    res = cli(
        "run", "--suite", "classic", "--tasks", "Pendulum", "--agents", "td3:hidden=16x16,batch_size=16",
        "--seeds", "2",
        "--preset", "smoke", "--steps", "600", "--eval-every", "300", "--eval-episodes", "1",
        "--vectorize-seeds", vectorize, "--workers", "1", "--store", str(tmp_path / "s.db"),
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    plan = next(line for line in res.stdout.splitlines() if line.startswith("plan:"))
    assert "ETA ~" in plan and "(timing probe)" in plan


def test_a_fault_in_the_probe_is_the_etas_one_line_and_the_driver_lives_on(tmp_path: Path) -> None:
    """The probe runs plugin code in a process of its own: an env that fails to build there makes the ETA
    unknown, with the fault's one line, instead of taking the driver (and the whole plan) down."""
    import dataclasses

    task = registry.get_task("Pendulum", "classic")
    broken = dataclasses.replace(task, upstream_id="NoSuchEnv-v0")
    budget = registry.get_suite("classic").presets["smoke"]
    specs = plan.grid("classic", [broken], [agentspec.parse("td3")], [0], lambda t: budget)
    eta = probe_eta(plan.group_seeds(specs, 1, tmp_path), 1, 1)
    assert eta.startswith("unknown: the timing probe failed: ") and "NoSuchEnv" in eta, eta
    assert "\n" not in eta


@pytest.mark.parametrize("width", [80, 120])
def test_the_progress_bars_fit_a_narrow_terminal_and_keep_the_step_count(width: int) -> None:
    """At 80 columns a long run label and its evaluation shorten; the bar, the step count and the time left
    stay on the line."""
    import io

    from rich.console import Console
    from rich.progress import Progress

    out = io.StringIO()
    console = Console(file=out, width=width, force_terminal=True, color_system=None)
    bars = Progress(*progress_columns(), console=console, auto_refresh=False, expand=True)
    label = "dmc/cartpole-swingup-v1 sac+expectile:tau=0.9 seed 3"
    run = bars.add_task(label, total=100_000, info="eval 156.6 at step 30000, 16 steps/s")
    bars.update(run, completed=34_000)
    console.print(bars.get_renderable())
    [line] = out.getvalue().splitlines()
    assert len(line) <= width and "34000/100000" in line and "━" in line and "-:--:--" in line, line
    assert (label in line) == (width >= 120), line  # cut with an ellipsis only where it does not fit
