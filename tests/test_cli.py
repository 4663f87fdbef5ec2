"""The `viac-bench` console script: list, --version, --help, and one-line errors with exit status 2."""

from __future__ import annotations

import json

import pytest
from conftest import cli

from viac_bench.cli.main import build_parser


def _json(*args: str) -> list[dict]:
    proc = cli(*args, "--format", "json")
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_list_suites_shows_the_built_ins_with_their_package() -> None:
    rows = {r["name"]: r for r in _json("list", "suites")}
    assert {"classic", "mujoco", "dmc", "dmc-easy", "sparse", "metaworld", "multiagent"} <= set(rows)
    for name in ("classic", "dmc", "sparse", "metaworld"):
        assert rows[name]["package"] == "viac-bench-tasks" and rows[name]["status"] == "ok"
    assert rows["dmc"]["tasks"] == 12


@pytest.mark.parametrize(("suite", "count"), [("dmc", 12), ("sparse", 12), ("metaworld", 10), ("classic", 4)])
def test_list_tasks_of_a_suite(suite: str, count: int) -> None:
    rows = _json("list", "tasks", "--suite", suite)
    assert len(rows) == count if suite != "sparse" else len(rows) >= count
    assert all(suite in r["suites"].split(",") and r["status"] == "ok" for r in rows)


def test_list_tasks_table_names_the_paper_tasks() -> None:
    proc = cli("list", "tasks", "--suite", "dmc")
    assert proc.returncode == 0
    for name in ("dmc/humanoid-run-v1", "dmc/quadruped-walk-v1", "dmc/fish-swim-v1", "dmc/cheetah-run-v1"):
        assert name in proc.stdout


def test_list_check_imports_dependencies() -> None:
    rows = _json("list", "suites", "--check")
    assert all(r["status"] == "ok" for r in rows), rows


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["list", "tasks", "--suite", "dcm"], "unknown suite 'dcm'; valid: classic,"),
        (["list", "taks"], "invalid choice: 'taks'"),
        (["list", "tasks", "--format", "xml"], "invalid choice: 'xml'"),
        (["list", "agents", "--suite", "dmc"], "--suite applies to"),
        (["lst"], "invalid choice: 'lst'"),
        (["list", "tasks", "--bogus"], "unrecognized arguments: --bogus"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args: list[str], needle: str) -> None:
    proc = cli(*args)
    assert proc.returncode == 2
    assert needle in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "Traceback" not in proc.stderr


def test_version_names_the_framework_and_plugins() -> None:
    proc = cli("--version")
    assert proc.returncode == 0
    assert proc.stdout.startswith("viac-bench 0.") and "viac-bench-tasks" in proc.stdout


@pytest.mark.parametrize("command", sorted(build_parser()._subparsers._group_actions[0].choices))  # noqa: SLF001
def test_every_command_has_help(command: str) -> None:
    proc = cli(command, "--help")
    assert proc.returncode == 0 and "usage: viac-bench" in proc.stdout
