"""The import contracts of pyproject.toml (`[tool.importlinter]`): plugins (viac_bench_tasks,
viac_bench_agents and a third party's, examples/plugin-agent) import only the framework's ground floor and
never reach the runner, store, CLI or leaderboard; the framework imports no plugin by name; plugins import
each other not at all. Every import statement counts, function-level ones included."""

import ast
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


# Strongly connected components of the import graph of `package` (Tarjan), every import statement counted,
# function-level ones and those under `if TYPE_CHECKING:` too (an annotation that needs a loop is a layer
# in the wrong place); printed as JSON, one list of modules per cycle.
_CYCLES = """
import json, sys
import grimp
graph = grimp.build_graph(sys.argv[1], exclude_type_checking_imports=False)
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
    itself through imports, function-level and type-checking ones included."""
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


# --- function-level imports -----------------------------------------------------------------------------

#: What a function may import lazily: packages whose import costs a command's start (or the driver's
#: torch-free rule) that only some paths need.
HEAVY = frozenset(
    {"torch", "numpy", "scipy", "matplotlib", "ray", "rich", "gymnasium", "tensorboard", "wandb", "grimp"}
)


def _modules(package: Path) -> dict[str, Path]:
    out = {}
    for path in package.rglob("*.py"):
        name = ".".join(path.relative_to(package.parent).with_suffix("").parts).removesuffix(".__init__")
        out[name] = path
    return out


def _module_level_imports(path: Path) -> set[str]:
    """What importing `path` imports at once: its top-level imports, outside `if TYPE_CHECKING:`."""
    found: set[str] = set()

    def visit(body: list[ast.stmt]) -> None:
        for node in body:
            if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
                continue
            if isinstance(node, ast.Import):
                found.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module:
                found.add(node.module)
                found.update(f"{node.module}.{a.name}" for a in node.names)
            elif isinstance(node, (ast.If, ast.Try)):
                visit(node.body)
                visit(node.orelse)
                for handler in getattr(node, "handlers", []):
                    visit(handler.body)

    visit(ast.parse(path.read_text()).body)
    return found


def _heavy_closure(modules: dict[str, Path]) -> dict[str, set[str]]:
    """For each module, the heavy packages its import pulls in (transitively, module level only)."""
    direct = {m: _module_level_imports(p) for m, p in modules.items()}
    for m in modules:  # importing a.b.c imports a and a.b first
        parts = m.split(".")
        direct[m] |= {".".join(parts[:i]) for i in range(1, len(parts))}
    out: dict[str, set[str]] = {}
    for start in modules:
        seen, todo, heavy = set(), [start], set()
        while todo:
            m = todo.pop()
            if m in seen:
                continue
            seen.add(m)
            for dep in direct.get(m, ()):
                if dep in modules:
                    todo.append(dep)
                elif dep.split(".")[0] in HEAVY:
                    heavy.add(dep.split(".")[0])
        out[start] = heavy
    return out


def _function_level_imports(path: Path) -> list[tuple[int, str, str, bool]]:
    """(line, imported module, the reason comment) of every import inside a function (`from a import b`:
    `a.b`, which is a module or a name of `a`); the reason is a `# lazy: ...` comment on the import's line or
    around the block of imports it belongs to; and whether it is an optional import (`except ImportError`)."""
    lines = path.read_text().splitlines()
    out = []
    tree = ast.parse(path.read_text())
    optional = {  # `try: import x / except ImportError:`, a package or platform module that may be missing
        s.lineno
        for t in ast.walk(tree)
        if isinstance(t, ast.Try)
        and any("ImportError" in ast.unparse(h.type) for h in t.handlers if h.type is not None)
        for s in t.body
        if isinstance(s, (ast.Import, ast.ImportFrom))
    }
    for node in ast.walk(tree):
        if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        for stmt in ast.walk(node):
            if isinstance(stmt, (ast.Import, ast.ImportFrom)):
                if isinstance(stmt, ast.Import):
                    module = stmt.names[0].name
                else:
                    module = f"{stmt.module}.{stmt.names[0].name}"
                first = stmt.lineno
                while first > 1 and re.match(r"\s*(import |from \S+ import )", lines[first - 2]):
                    first -= 1  # the block of imports this one belongs to
                comments = [lines[stmt.lineno - 1], lines[first - 1], lines[first - 2] if first > 1 else ""]
                reason = next((c.split("# lazy:", 1)[1].strip() for c in comments if "# lazy:" in c), "")
                out.append((stmt.lineno, module, reason, stmt.lineno in optional))
    return sorted(set(out))


def test_every_function_level_import_keeps_a_heavy_package_off_a_start_and_says_so():
    """A function-level import only where the module level would pull a heavy package (torch, numpy,
    matplotlib, ray, ...) into a command or the torch-free driver that does not need it, or where the module
    may be missing (`except ImportError`), each with a one-line `# lazy:` reason; anything else is imported at
    module level, where the import graph (and the cycle check above) sees it."""
    package = ROOT / "viac_bench"
    modules = _modules(package)
    heavy = _heavy_closure(modules)
    wrong = []
    for path in sorted(modules.values()):
        at_top = _module_level_imports(path)
        for line, module, reason, optional in _function_level_imports(path):
            parent = module.rpartition(".")[0]
            costly = module.split(".")[0] in HEAVY or bool(heavy.get(module) or heavy.get(parent))
            where = f"{path.relative_to(ROOT)}:{line} imports {module}"
            if module in at_top or (module not in modules and parent in at_top and parent in modules):
                wrong.append(f"{where}: already imported at module level")
            elif not costly and not optional:
                wrong.append(f"{where}: nothing heavy, import it at module level")
            elif not reason:
                wrong.append(f"{where}: say why with a `# lazy: <reason>` comment")
    assert wrong == [], "\n".join(wrong)


def test_the_function_level_import_check_is_not_vacuous(tmp_path):
    copy = tmp_path / "viac_bench"
    shutil.copytree(ROOT / "viac_bench", copy, ignore=shutil.ignore_patterns("__pycache__"))
    source = copy / "cli" / "table.py"
    source.write_text(source.read_text() + "\n\ndef _probe():\n    import json\n    import torch\n")
    found = _function_level_imports(source)
    assert [(m, r) for _, m, r, _ in found] == [("json", ""), ("torch", "")]
    assert _function_level_imports(copy / "run" / "worker.py")  # the worker imports the loop lazily
    assert _heavy_closure(_modules(copy))["viac_bench.learning.targets"] == {"torch"}
    assert _heavy_closure(_modules(copy))["viac_bench.contracts"] == set()
