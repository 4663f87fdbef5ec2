"""DESIGN.md section 1: plugins import only the ground floor; the framework imports no plugin by name."""

import ast
from pathlib import Path

import viac_bench_agents

import viac_bench

GROUND_FLOOR = {
    "viac_bench",
    "viac_bench.api",
    "viac_bench.targets",
    "viac_bench.buffer",
    "viac_bench.prioritized",
    "viac_bench.testing",
}


def _imports(path: Path) -> set[str]:
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
    return out


def test_agents_plugin_imports_only_the_ground_floor():
    for path in Path(viac_bench_agents.__file__).parent.glob("*.py"):
        framework = {m for m in _imports(path) if m.split(".")[0] == "viac_bench"}
        assert framework <= GROUND_FLOOR, f"{path.name} imports {sorted(framework - GROUND_FLOOR)}"


def test_framework_never_imports_a_plugin():
    for path in Path(viac_bench.__file__).parent.glob("*.py"):
        plugins = {m for m in _imports(path) if m.split(".")[0].startswith("viac_bench_")}
        assert not plugins, f"{path.name} imports {sorted(plugins)}"


def test_example_plugin_imports_only_the_ground_floor():
    """A third party's package (examples/plugin-agent) needs nothing of viac-bench beyond the ground floor,
    and no built-in plugin: it would work where only viac-bench is installed."""
    example = Path(__file__).resolve().parents[1] / "examples" / "plugin-agent" / "viac_bench_example"
    paths = sorted(example.glob("*.py"))
    assert paths
    for path in paths:
        imported = _imports(path)
        framework = {m for m in imported if m.split(".")[0] == "viac_bench"}
        assert framework <= GROUND_FLOOR, f"{path.name} imports {sorted(framework - GROUND_FLOOR)}"
        builtins = {m for m in imported if m.split(".")[0] in ("viac_bench_agents", "viac_bench_tasks")}
        assert not builtins, f"{path.name} imports {sorted(builtins)}"
