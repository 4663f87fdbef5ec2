"""The distributions install only their own import names: never a top-level `tasks` or `agents`.

That holds for viac-bench's three and for the example third-party plugin (examples/plugin-agent) alike."""

from __future__ import annotations

import importlib.metadata as md
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from conftest import REPO

DISTS = {
    "viac-bench": "viac_bench",
    "viac-bench-tasks": "viac_bench_tasks",
    "viac-bench-agents": "viac_bench_agents",
    "viac-bench-example-plugin": "viac_bench_example",
}
SOURCES = {
    "viac-bench": REPO,
    "viac-bench-tasks": REPO / "tasks",
    "viac-bench-agents": REPO / "agents",
    "viac-bench-example-plugin": REPO / "examples" / "plugin-agent",
}
#: The entry-point groups each plugin distribution's wheel must declare.
ENTRY_POINT_GROUPS = {
    "viac-bench-tasks": {"viac_bench.tasks"},
    "viac-bench-agents": {"viac_bench.agents", "viac_bench.operators"},
    "viac-bench-example-plugin": {"viac_bench.tasks", "viac_bench.agents", "viac_bench.operators"},
}


@pytest.mark.parametrize("name", ["tasks", "agents"])
def test_generic_names_are_not_importable_after_install(name: str, tmp_path: Path) -> None:
    # From a neutral directory: inside the repo, the folders tasks/ and agents/ would be namespace packages.
    proc = subprocess.run(
        [sys.executable, "-c", f"import {name}"], capture_output=True, text=True, cwd=tmp_path, check=False
    )
    assert proc.returncode != 0
    assert f"No module named '{name}'" in proc.stderr


def test_our_import_names_resolve_to_the_repository(tmp_path: Path) -> None:
    modules = list(DISTS.values())
    code = f"import importlib; [print(importlib.import_module(m).__file__) for m in {modules!r}]"
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, check=True
    )
    files = [Path(f) for f in proc.stdout.split()]
    for (dist, module), file in zip(DISTS.items(), files, strict=True):
        assert file.is_relative_to(SOURCES[dist] / module), (dist, file)


def test_distributions_are_installed_with_matching_versions() -> None:
    import importlib

    for dist, module in DISTS.items():
        assert md.version(dist) == importlib.import_module(module).__version__, dist


def test_plugin_folders_hold_no_init() -> None:
    assert not (REPO / "tasks" / "__init__.py").exists()
    assert not (REPO / "agents" / "__init__.py").exists()
    assert not (REPO / "examples" / "__init__.py").exists()
    assert not (REPO / "examples" / "plugin-agent" / "__init__.py").exists()


@pytest.mark.parametrize("dist", sorted(DISTS))
def test_built_wheel_contains_only_its_own_package_and_builds_quietly(dist: str, tmp_path: Path) -> None:
    source = SOURCES[dist]
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(tmp_path),
            str(source),
        ],
        check=True,
        capture_output=True,
        text=True,
        env={k: v for k, v in os.environ.items() if k != "PYTHONWARNINGS"},  # every warning shows
    )
    # pip relays the build backend's warnings (a `license = {text = ...}` table printed a
    # SetuptoolsDeprecationWarning block per package and build step); a build prints none
    output = proc.stdout + proc.stderr
    assert "BuildBackendWarning" not in output and "eprecat" not in output, output
    (wheel,) = tmp_path.glob(f"{dist.replace('-', '_')}-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    metadata = zipfile.ZipFile(wheel).read(next(n for n in names if n.endswith(".dist-info/METADATA")))
    assert b"License-Expression: MIT" in metadata and any(n.endswith("licenses/LICENSE") for n in names)
    tops = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert tops == {DISTS[dist]}
    assert f"{DISTS[dist]}/py.typed" in names  # PEP 561: its annotations reach its users' type checkers
    if dist in ENTRY_POINT_GROUPS:  # plugins (built-in or not) register through entry points only
        (ep_file,) = [n for n in names if n.endswith(".dist-info/entry_points.txt")]
        text = zipfile.ZipFile(wheel).read(ep_file).decode()
        assert {line.strip("[]") for line in text.splitlines() if line.startswith("[")} == ENTRY_POINT_GROUPS[
            dist
        ]


def test_ci_runs_the_readme_test_command() -> None:
    readme = (REPO / "README.md").read_text()
    lines = readme.splitlines()
    marker = lines.index("<!-- test-command -->")
    assert lines[marker + 1].startswith("```")
    command = lines[marker + 2]
    assert "pytest" in command and "scripts/setup.sh" in command
    proc = subprocess.run(
        ["sed", "-n", "/<!-- test-command -->/{n;n;p;q}", "README.md"],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert proc.stdout.strip() == command  # the very line .ci/run evaluates
    ci = (REPO / ".ci" / "run").read_text()
    assert "sed -n '/<!-- test-command -->/{n;n;p;q}' README.md" in ci
    assert ".venv/bin/mypy" in ci  # the types of every package (pyproject.toml's [tool.mypy] files)
