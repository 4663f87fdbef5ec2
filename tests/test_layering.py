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

from importlinter.cli import lint_imports

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "pyproject.toml"


def _lint(env_path: Path | None = None) -> subprocess.CompletedProcess[str]:
    """`lint-imports` on the repository's contracts, in a fresh interpreter (with `env_path` first on
    sys.path, so a package there shadows the installed one)."""
    code = (
        "import sys; from importlinter.cli import lint_imports; "
        f"sys.exit(lint_imports(config_filename={str(CONFIG)!r}, no_cache=True, no_logo=True))"
    )
    env = {**os.environ, "NO_COLOR": "1", "COLUMNS": "200"}
    if env_path is not None:
        env["PYTHONPATH"] = str(env_path)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT)


def test_every_import_contract_is_kept(capsys):
    code = lint_imports(config_filename=str(CONFIG), no_cache=True, no_logo=True)
    assert code == 0, capsys.readouterr().out


def test_a_function_level_import_beyond_the_ground_floor_breaks_the_contract(tmp_path):
    """The contract is not vacuous: a copy of the example plugin that imports the env wrapper inside a
    function (as the pettingzoo builder once did) is reported, file and line."""
    copy = tmp_path / "viac_bench_example"
    shutil.copytree(ROOT / "examples" / "plugin-agent" / "viac_bench_example", copy)
    ddpg = copy / "ddpg.py"
    ddpg.write_text(ddpg.read_text() + "\n\ndef _wrap(env):\n    from viac_bench.envs import TaskEnv\n")
    line = ddpg.read_text().splitlines().index("    from viac_bench.envs import TaskEnv") + 1
    result = _lint(tmp_path)
    assert result.returncode != 0, result.stdout + result.stderr
    assert "viac_bench_example is not allowed to import viac_bench.envs" in result.stdout
    assert re.search(rf"viac_bench_example\.ddpg -> viac_bench\.envs \(l\.{line}\)", result.stdout)


def test_the_plugin_guide_names_the_ground_floor_of_the_contract():
    """docs/plugins.md lists, for plugin authors, exactly the modules the `ground-floor` contract allows."""
    config = tomllib.loads(CONFIG.read_text())["tool"]["importlinter"]
    (contract,) = [c for c in config["contracts"] if c["id"] == "ground-floor"]
    allowed = {expr.split("->")[1].strip() for expr in contract["allowed_imports"]}
    guide = (ROOT / "docs" / "plugins.md").read_text()
    section = guide.split("## What a plugin may import", 1)[1].split("\n## ", 1)[0]
    assert set(re.findall(r"`(viac_bench\.[a-z_]+)`", section)) == allowed
