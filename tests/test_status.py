"""`viac-bench status` on a big store: a summary by task and agent with the runs that need a look, and
filters by status, task and agent (table and JSON alike)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from run_helpers import declare_run

from viac_bench.cli import main as cli_module
from viac_bench.results.store import Store


@pytest.fixture(scope="module")
def big(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """45 runs: 2 tasks x 3 agents x 5 or 8 seeds; one failed, the rest completed or pending."""
    path = tmp_path_factory.mktemp("status") / "r.db"
    with Store(path) as store:
        n = 0
        for task in ("classic/Pendulum-v1", "classic/InvertedPendulum-v1"):
            for agent in ("td3", "td3+expectile", "sac"):
                for seed in range(5 if (task, agent) == ("classic/InvertedPendulum-v1", "sac") else 8):
                    key = f"{task[8:12]}-{agent}-{seed}"
                    budget = {"steps": 10, "eval_every": 10, "eval_episodes": 1}
                    declare_run(store, key, seed=seed, task_id=task, agent=agent, config={}, budget=budget)
                    n += 1
                    if seed < 3:
                        store.mark_running(key)
                        store.add_evaluation(
                            key, step=10, updates=1, wall_s=1.0, returns=[-1.0], lengths=[10]
                        )
                        store.set_progress(key, 10, 1.0)
                        store.finish_run(key, "completed")
        store.mark_running("Pend-sac-7")
        store.finish_run("Pend-sac-7", "failed", error="FloatingPointError: critic loss is nan", error_step=5)
    assert n == 45
    return path


def _status(capsys: pytest.CaptureFixture[str], *args: str) -> str:
    assert cli_module.main(["status", *args]) == 0
    return capsys.readouterr().out


def test_many_runs_are_summarized_by_task_and_agent_with_the_failed_ones_listed(
    big: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = _status(capsys, "--store", str(big))
    lines = out.splitlines()
    assert (
        lines[0]
        == "45 runs: 26 pending, 0 running, 18 completed, 1 failed, 0 interrupted; 180/450 env steps (40.0%)"
    )
    assert any(line.split()[:3] == ["classic/Pendulum-v1", "sac", "8"] for line in lines), out
    assert "1 run(s) to look at:" in out and "Pend-sac-7" in out and "critic loss is nan" in out
    assert "Pend-td3-0" not in out  # a completed run is not listed one by one
    assert lines[-1] == "(--runs lists all 45 runs; --status, --task and --agent choose which)"
    assert len(_status(capsys, "--store", str(big), "--runs").splitlines()) == 1 + 2 + 45


def test_filters_choose_the_runs_in_the_table_and_in_json(
    big: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = _status(capsys, "--store", str(big), "--status", "failed")
    assert (
        out.splitlines()[0].startswith("1 runs: 0 pending, 0 running, 0 completed, 1 failed")
        and "Pend-sac-7" in out
    )
    out = _status(capsys, "--store", str(big), "--task", "InvertedPendulum", "--agent", "sac")
    assert out.splitlines()[0].startswith("5 runs: 2 pending, 0 running, 3 completed")
    doc = json.loads(_status(capsys, "--store", str(big), "--status", "completed", "--format", "json"))
    assert doc["counts"]["completed"] == 18 and len(doc["runs"]) == 18
    assert {r["status"] for r in doc["runs"]} == {"completed"}
    assert cli_module.main(["status", "--store", str(big), "--agent", "ddpg"]) == 0
    assert "no run of the 45 in the store matches the filters" in capsys.readouterr().err


def test_a_run_an_older_driver_stored_as_interrupted_before_starting_it_reads_as_pending(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Drivers before 37882ca stored every run of their plan as interrupted when they stopped, runs they had
    not started too: status and the leaderboard count such a run (no start time) as pending, and a run that
    did start and was stopped as interrupted."""
    path = tmp_path / "r.db"
    budget = {"steps": 10, "eval_every": 10, "eval_episodes": 1}
    with Store(path) as store:
        for seed, key in enumerate(("done", "stopped", "never")):
            declare_run(
                store, key, seed=seed, task_id="classic/Pendulum-v1", agent="td3", config={}, budget=budget
            )
        store.mark_running("done")
        store.add_evaluation("done", step=10, updates=1, wall_s=1.0, returns=[-1.0], lengths=[10])
        store.set_progress("done", 10, 1.0)
        store.finish_run("done", "completed")
        store.mark_running("stopped")
        for key in ("stopped", "never"):  # what such a driver stored for each run it had not finished
            store.finish_run(key, "interrupted", error="the driver stopped before the run finished")
    doc = json.loads(_status(capsys, "--store", str(path), "--format", "json"))
    assert {r["key"]: (r["status"], r["error"]) for r in doc["runs"]} == {
        "done": ("completed", ""),
        "stopped": ("interrupted", "the driver stopped before the run finished"),
        "never": ("pending", ""),
    }
    assert cli_module.main(["leaderboard", "--store", str(path), "--format", "json"]) == 0
    meta = json.loads(capsys.readouterr().out)["meta"]
    assert meta["excluded_runs"] == {"interrupted": 1, "pending": 1}
