"""The import contracts of pyproject.toml (`[tool.importlinter]`): plugins (viac_bench_tasks,
viac_bench_agents and a third party's, examples/plugin-agent) import only the framework's ground floor and
never reach the runner, store, CLI or leaderboard; the framework imports no plugin by name; plugins import
each other not at all. Every import statement counts, function-level ones included."""

import json
import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "pyproject.toml"


def _lint(env_path: Path) -> subprocess.CompletedProcess[str]:
    """`lint-imports` on the repository's contracts, in a fresh interpreter (with `env_path` first on
    sys.path, so a package there shadows the installed one)."""
    code = (
        "import sys; from importlinter.cli import lint_imports; "
        f"sys.exit(lint_imports(config_filename={str(CONFIG)!r}, no_cache=True, no_logo=True))"
    )
    env = {**os.environ, "NO_COLOR": "1", "COLUMNS": "200", "PYTHONPATH": str(env_path)}
    # run in env_path: `python -c` puts the working directory first on sys.path (the repository's root
    # would shadow a copy of viac_bench)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=env_path)


def test_every_import_contract_is_kept():
    # In a fresh interpreter, as for the copies below: in-process, import-linter would see whatever earlier
    # tests left on sys.path, and its console writes to the stream it found at import time.
    result = _lint(ROOT)
    assert result.returncode == 0, result.stdout + result.stderr
    assert " kept, 0 broken." in result.stdout, result.stdout


@pytest.mark.parametrize(
    ("package", "module", "statement", "forbidden"),
    [
        # a builder importing the framework's env wrapper inside the function that builds the env
        ("tasks/viac_bench_tasks", "_builders", "from viac_bench.envs import TaskEnv", "viac_bench.envs"),
        ("agents/viac_bench_agents", "td3", "from viac_bench.run.plan import run_key", "viac_bench.run"),
        (
            "examples/plugin-agent/viac_bench_example",
            "ddpg",
            "from viac_bench.results import store",
            "viac_bench.results",
        ),
        ("viac_bench", "core.registry", "import viac_bench_agents.td3", "viac_bench_agents"),
        # the store (results layer) reaching up into the run layer
        ("viac_bench", "results.store", "from viac_bench.run import plan", "viac_bench.run"),
    ],
    ids=["tasks", "agents", "example", "framework", "framework-layers"],
)
def test_a_function_level_import_across_the_floor_breaks_a_contract(
    tmp_path, package, module, statement, forbidden
):
    """The contracts are not vacuous, for every package: a copy of it with `statement` inside a function
    (shadowing the installed package) is reported, file and line."""
    name = Path(package).name
    copy = tmp_path / name
    shutil.copytree(ROOT / package, copy, ignore=shutil.ignore_patterns("__pycache__"))
    source = copy / f"{module.replace('.', '/')}.py"
    source.write_text(source.read_text() + f"\n\ndef _probe():\n    {statement}\n")
    line = len(source.read_text().splitlines())
    result = _lint(tmp_path)
    assert result.returncode != 0, result.stdout + result.stderr
    assert re.search(rf"{name}[.\w]* is not allowed to import {forbidden}\b", result.stdout), result.stdout
    assert re.search(rf"{name}\.{re.escape(module)} -> {forbidden}[.\w]* \(l\.{line}\)", result.stdout), (
        result.stdout
    )


def test_the_plugin_guide_names_the_ground_floor_of_the_contract():
    """docs/plugins.md lists, for plugin authors, exactly the modules the `ground-floor` contract allows."""
    config = tomllib.loads(CONFIG.read_text())["tool"]["importlinter"]
    (contract,) = [c for c in config["contracts"] if c["id"] == "ground-floor"]
    allowed = {expr.split("->")[1].strip().removesuffix(".**") for expr in contract["allowed_imports"]}
    guide = (ROOT / "docs" / "plugins.md").read_text()
    section = guide.split("## What a plugin may import", 1)[1].split("\n## ", 1)[0]
    named = set(re.findall(r"`(viac_bench(?:\.[a-z_]+)+)`", section))
    assert {m for m in named if m in allowed or m.rpartition(".")[0] not in allowed} == allowed


# Strongly connected components of the import graph of `package` (Tarjan), every import statement counted
# except those under `if TYPE_CHECKING:`; printed as JSON, one list of modules per cycle.
_CYCLES = """
import json, sys
import grimp
graph = grimp.build_graph(sys.argv[1], exclude_type_checking_imports=True)
index, low, on, stack, cycles = {}, {}, set(), [], []
sys.setrecursionlimit(10_000)
def visit(v):
    index[v] = low[v] = len(index); stack.append(v); on.add(v)
    for w in sorted(graph.find_modules_directly_imported_by(v)):
        if w not in graph.modules:
            continue
        if w not in index:
            visit(w); low[v] = min(low[v], low[w])
        elif w in on:
            low[v] = min(low[v], index[w])
    if low[v] == index[v]:
        comp = []
        while True:
            w = stack.pop(); on.discard(w); comp.append(w)
            if w == v:
                break
        if len(comp) > 1:
            cycles.append(sorted(comp))
for m in sorted(graph.modules):
    if m not in index:
        visit(m)
print(json.dumps(cycles))
"""


def _cycles(env_path: Path, package: str) -> list[list[str]]:
    env = {**os.environ, "PYTHONPATH": str(env_path)}
    proc = subprocess.run(
        [sys.executable, "-c", _CYCLES, package],
        capture_output=True,
        text=True,
        env=env,
        cwd=env_path,
        check=True,
    )
    return json.loads(proc.stdout)


@pytest.mark.parametrize(
    "package",
    [
        "viac_bench",
        "tasks/viac_bench_tasks",
        "agents/viac_bench_agents",
        "examples/plugin-agent/viac_bench_example",
    ],
)
def test_no_package_has_an_import_cycle(package):
    """Within each package too (the layers contract sees only imports across layers): no module reaches
    itself through imports, function-level ones included."""
    root = ROOT / Path(package).parent
    assert _cycles(root, Path(package).name) == []


def test_an_import_cycle_is_found(tmp_path):
    """The cycle check is not vacuous: a function-level import of the CLI's entry module from a command
    module that the entry module imports is a cycle."""
    copy = tmp_path / "viac_bench"
    shutil.copytree(ROOT / "viac_bench", copy, ignore=shutil.ignore_patterns("__pycache__"))
    source = copy / "cli" / "results.py"
    source.write_text(source.read_text() + "\n\ndef _probe():\n    from viac_bench.cli import main\n")
    assert _cycles(tmp_path, "viac_bench") == [["viac_bench.cli.main", "viac_bench.cli.results"]]
