"""The import contracts of pyproject.toml (`[tool.importlinter]`): plugins (viac_bench_tasks,
viac_bench_agents and a third party's, examples/plugin-agent) import only the framework's ground floor and
never reach the runner, store, CLI or leaderboard; the framework imports no plugin by name; plugins import
each other not at all. Every import statement counts, function-level ones included."""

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
        ("agents/viac_bench_agents", "td3", "from viac_bench.runner import run_key", "viac_bench.runner"),
        (
            "examples/plugin-agent/viac_bench_example",
            "ddpg",
            "from viac_bench import store",
            "viac_bench.store",
        ),
        ("viac_bench", "registry", "import viac_bench_agents.td3", "viac_bench_agents"),
    ],
    ids=["tasks", "agents", "example", "framework"],
)
def test_a_function_level_import_across_the_floor_breaks_a_contract(
    tmp_path, package, module, statement, forbidden
):
    """The contracts are not vacuous, for every package: a copy of it with `statement` inside a function
    (shadowing the installed package) is reported, file and line."""
    name = Path(package).name
    copy = tmp_path / name
    shutil.copytree(ROOT / package, copy, ignore=shutil.ignore_patterns("__pycache__"))
    source = copy / f"{module}.py"
    source.write_text(source.read_text() + f"\n\ndef _probe():\n    {statement}\n")
    line = len(source.read_text().splitlines())
    result = _lint(tmp_path)
    assert result.returncode != 0, result.stdout + result.stderr
    assert f"{name} is not allowed to import {forbidden}" in result.stdout, result.stdout
    assert re.search(rf"{name}\.{module} -> {forbidden}[.\w]* \(l\.{line}\)", result.stdout), result.stdout


def test_the_plugin_guide_names_the_ground_floor_of_the_contract():
    """docs/plugins.md lists, for plugin authors, exactly the modules the `ground-floor` contract allows."""
    config = tomllib.loads(CONFIG.read_text())["tool"]["importlinter"]
    (contract,) = [c for c in config["contracts"] if c["id"] == "ground-floor"]
    allowed = {expr.split("->")[1].strip() for expr in contract["allowed_imports"]}
    guide = (ROOT / "docs" / "plugins.md").read_text()
    section = guide.split("## What a plugin may import", 1)[1].split("\n## ", 1)[0]
    assert set(re.findall(r"`(viac_bench\.[a-z_]+)`", section)) == allowed
