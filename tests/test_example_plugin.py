"""The plugin path end to end, through a package outside viac-bench installed with pip.

examples/plugin-agent (distribution viac-bench-example-plugin, installed by scripts/setup.sh) adds the
algorithm `ddpg`, the operator `softmax` and the suite `delayed` by entry points alone. Here the real
console script lists them with the package's name and version, a smoke `run` uses all three (the new
operator with the built-in td3, the new algorithm with the built-in expectile), and the leaderboard ranks
them. The package's own tests (examples/plugin-agent/tests) run its conformance checks.
"""

from __future__ import annotations

import importlib.metadata as md
import json
from pathlib import Path

import pytest
from conftest import REPO, cli

DIST = "viac-bench-example-plugin"
AGENTS = ["ddpg+softmax:n=4", "td3+softmax:n=4", "ddpg+expectile"]

pytestmark = pytest.mark.skipif(
    not any(d.metadata["Name"] == DIST for d in md.distributions()),
    reason=f"{DIST} is installed by scripts/setup.sh (pip install -e examples/plugin-agent)",
)


def _json(*args: str) -> list[dict]:
    proc = cli(*args, "--format", "json")
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_the_example_is_installed_from_its_own_folder() -> None:
    dist = md.distribution(DIST)
    groups = {ep.group: ep.name for ep in dist.entry_points}
    assert groups == {
        "viac_bench.agents": "ddpg",
        "viac_bench.operators": "softmax",
        "viac_bench.tasks": "delayed",
    }
    import viac_bench_example

    assert Path(viac_bench_example.__file__).is_relative_to(REPO / "examples" / "plugin-agent")
    assert dist.version == viac_bench_example.__version__


@pytest.mark.slow
@pytest.mark.parametrize(
    ("what", "name"), [("agents", "ddpg"), ("operators", "softmax"), ("suites", "delayed")]
)
def test_list_shows_the_plugin_with_its_package_and_version(what: str, name: str) -> None:
    proc = cli("list", what)  # the table a user reads (the json format carries the same rows)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    header = lines[0].split()
    (row,) = [dict(zip(header, ln.split(), strict=False)) for ln in lines[2:] if ln.split()[0] == name]
    assert (row["package"], row["version"], row["status"]) == (DIST, md.version(DIST), "ok"), proc.stdout


@pytest.mark.slow
def test_list_tasks_of_the_plugin_suite() -> None:
    rows = _json("list", "tasks", "--suite", "delayed")
    assert [r["id"] for r in rows] == ["delayed/Pendulum-v1", "delayed/InvertedPendulum-v1"]
    assert all(r["package"] == DIST and r["status"] == "ok" for r in rows)


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One smoke run of the plugin's suite with its algorithm and operator, each combined with a built-in.

    600 env steps after the smoke preset's 500 random ones: 100 updates, so every operator really builds
    critic targets; one torch thread per run keeps it fast on a small shared machine."""
    path = tmp_path_factory.mktemp("plugin") / "results.db"
    # fmt: off
    args = ["run", "--suite", "delayed", "--tasks", "Pendulum", "--agents", *AGENTS, "--preset", "smoke",
            "--seeds", "1", "--steps", "600", "--eval-every", "300", "--eval-episodes", "1",
            "--workers", "1", "--torch-threads", "1", "--no-probe", "--store", str(path)]
    # fmt: on
    proc = cli(*args)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "summary: 3 completed, 0 failed" in proc.stdout, proc.stdout
    return path


@pytest.mark.slow
def test_a_smoke_run_uses_the_plugins_algorithm_operator_and_suite(store: Path) -> None:
    rows = _json("results", "--store", str(store))
    assert {r["agent"] for r in rows} == set(AGENTS)
    assert {(r["suite"], r["task"]) for r in rows} == {("delayed", "delayed/Pendulum-v1")}
    last = {r["agent"]: r for r in rows if r["step"] == 600}
    assert all(r["updates"] == 100 for r in last.values()), last


@pytest.mark.slow
def test_the_leaderboard_ranks_the_plugins_agents(store: Path) -> None:
    proc = cli("leaderboard", "--store", str(store))
    assert proc.returncode == 0, proc.stderr
    assert "# Leaderboard: suite delayed" in proc.stdout
    for agent in AGENTS:
        assert f"| {agent} |" in proc.stdout, proc.stdout
    meta = json.loads(cli("leaderboard", "--store", str(store), "--format", "json").stdout)["meta"]
    assert sorted(meta["agents"]) == sorted(AGENTS) and meta["tasks"] == ["delayed/Pendulum-v1"]
    assert meta["packages"][DIST] == md.version(DIST)  # the plugin's version is part of the provenance
