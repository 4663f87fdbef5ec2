"""docs/plugins.md stays true: its minimal suite, algorithm and operator pass the conformance checks, and the
registry errors it quotes are the ones a plugin author really sees."""

from __future__ import annotations

import importlib
import importlib.metadata as md
import json
import re
import sys
from pathlib import Path
from types import ModuleType

import pytest
from conftest import REPO, cli

from viac_bench.core import registry
from viac_bench.testing import check_agent, check_operator, check_suite

DOC = REPO / "docs" / "plugins.md"
EXAMPLES = dict(re.findall(r"<!-- checked-example: (\w+) -->\n```python\n(.*?)```", DOC.read_text(), re.S))


def _load(kind: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> ModuleType:
    """The doc's example `kind` as a module of its own (written to a file, imported as a plugin would be)."""
    name = f"plugins_doc_{kind}"
    (tmp_path / f"{name}.py").write_text(EXAMPLES[kind])
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, name, raising=False)
    return importlib.import_module(name)


def test_the_guide_has_one_checked_example_of_each_kind() -> None:
    assert set(EXAMPLES) == {"suite", "multiagent", "agent", "operator"}


def test_the_minimal_suite_conforms(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    check_suite(_load("suite", tmp_path, monkeypatch).SUITE)


def test_the_minimal_multiagent_suite_conforms_in_both_forms(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    suite = _load("multiagent", tmp_path, monkeypatch).SUITE
    assert all(t.multiagent for t in suite.tasks)
    check_suite(suite)  # check_task on the centralized form, check_multiagent_task on the multi-agent one


def test_the_minimal_algorithm_conforms_with_every_operator(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    plugin = _load("agent", tmp_path, monkeypatch).PLUGIN
    registry.agents.register(plugin.name, plugin, "plugins-doc")
    try:
        for op in registry.operators.names():
            check_agent(f"{plugin.name}+{op}", updates=4)
    finally:
        registry.agents.unregister(plugin.name)


def test_the_minimal_operator_conforms_with_every_algorithm(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    plugin = _load("operator", tmp_path, monkeypatch).PLUGIN
    registry.operators.register(plugin.name, plugin, "plugins-doc")
    try:
        check_operator(f"{plugin.name}:n=4", batch_size=16, updates=4)
    finally:
        registry.operators.unregister(plugin.name)


ACME = """
    from dataclasses import dataclass

    from viac_bench.contracts import OperatorPlugin
    from viac_bench_example.softmax import Softmax, SoftmaxConfig

    SOFTMAX = OperatorPlugin("softmax", SoftmaxConfig, Softmax, "acme's softmax")
    NOT_A_PLUGIN = Softmax
    MISNAMED = OperatorPlugin("soft-max", SoftmaxConfig, Softmax, "x")

    @dataclass
    class Mutable:
        n: int = 3

    @dataclass(frozen=True)
    class NoDefault:
        n: int

    MUTABLE = OperatorPlugin("mutable", Mutable, Softmax, "x")
    NODEFAULT = OperatorPlugin("nodefault", NoDefault, Softmax, "x")
"""


@pytest.mark.skipif(
    not any(d.metadata["Name"] == "viac-bench-example-plugin" for d in md.distributions()),
    reason="the quoted errors involve the example plugin (pip install -e examples/plugin-agent)",
)
def test_the_quoted_registry_errors_are_the_real_ones(plugin_env) -> None:
    env = plugin_env(
        "acme-plugin",
        "1.0",
        """
        [viac_bench.operators]
        softmax = acme_plugin:SOFTMAX
        broken = acme_broken:PLUGIN
        notaplugin = acme_plugin:NOT_A_PLUGIN
        misnamed = acme_plugin:MISNAMED
        mutable = acme_plugin:MUTABLE
        nodefault = acme_plugin:NODEFAULT
        """,
        {"acme_plugin.py": ACME, "acme_broken.py": "import libacme_missing\n"},
    )
    proc = cli("list", "operators", "--format", "json", env=env)
    assert proc.returncode == 0, proc.stderr
    statuses = {r["name"]: r["status"] for r in json.loads(proc.stdout)}
    doc = DOC.read_text()
    for name in ("softmax", "broken", "notaplugin", "misnamed", "mutable", "nodefault"):
        assert statuses[name].startswith("error: "), statuses[name]
        assert statuses[name].removeprefix("error: ") in doc, f"docs/plugins.md lacks: {statuses[name]}"
