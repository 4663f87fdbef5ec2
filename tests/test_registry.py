"""Registries: lazy, helpful on unknown names, strict on duplicates, tolerant of a broken plugin.

Third-party plugins here are real distributions (a *.dist-info with entry_points.txt on sys.path), found by
importlib.metadata exactly as an installed package would be.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from conftest import cli, make_distribution

from viac_bench.contracts.errors import DuplicateNameError, PluginLoadError, UnknownNameError, UsageError
from viac_bench.core import registry

HEAVY = (
    "torch",
    "gymnasium",
    "numpy",
    "dm_control",
    "shimmy",
    "gymnasium_robotics",
    "metaworld",
    "pettingzoo",
)


def _imported_after(code: str) -> dict[str, bool]:
    probe = f"""
import sys
{code}
mods = {HEAVY + ("viac_bench_tasks",)!r}
import json; print(json.dumps({{m: m in sys.modules for m in mods}}))
"""
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def test_import_viac_bench_imports_nothing_heavy() -> None:
    seen = _imported_after("import viac_bench, viac_bench.core.registry, viac_bench.contracts")
    assert not any(seen.values()), seen


def test_the_driver_side_of_a_run_imports_no_torch() -> None:
    """The plan, the events the workers send, the driver, the local executor, the store, the leaderboard
    and the CLI load without torch: only a worker's job (the loop, the agents) needs it."""
    modules = (
        "viac_bench.run.plan, viac_bench.run.events, viac_bench.run.driver, viac_bench.run.executors.local, "
        "viac_bench.run.progress, viac_bench.run.tracking, viac_bench.results.store, viac_bench.report, "
        "viac_bench.cli.main"
    )
    seen = _imported_after(f"import {modules}")
    assert not seen["torch"] and not seen["gymnasium"], seen


def test_listing_names_imports_no_plugin() -> None:
    seen = _imported_after("from viac_bench.core import registry; assert 'dmc' in registry.suites.names()")
    assert not any(seen.values()), seen


def test_loading_a_suite_imports_no_env_family() -> None:
    seen = _imported_after("from viac_bench.core import registry; registry.task_index()")
    assert seen["viac_bench_tasks"]
    assert not any(v for k, v in seen.items() if k != "viac_bench_tasks"), seen


def test_making_a_classic_env_imports_only_gymnasium() -> None:
    seen = _imported_after(
        "from viac_bench.core import registry; from viac_bench.envs import make_env; "
        "make_env(registry.get_task('classic/Pendulum-v1'), 0)"
    )
    assert seen["gymnasium"] and seen["numpy"]
    for family in ("torch", "dm_control", "shimmy", "gymnasium_robotics", "metaworld", "pettingzoo"):
        assert not seen[family], family


def test_unknown_suite_names_valid_ones_and_close_matches() -> None:
    with pytest.raises(UnknownNameError) as err:
        registry.get_suite("dcm")
    msg = str(err.value)
    assert "'dcm'" in msg and "classic" in msg and "sparse" in msg and "did you mean: dmc" in msg
    assert "\n" not in msg


def test_task_lookup_by_id_short_name_and_upstream_id() -> None:
    spec = registry.get_task("dmc/cheetah-run-v1")
    assert registry.get_task("cheetah-run", suite="dmc") is spec
    assert registry.get_task("dm_control/cheetah-run-v0") is spec
    assert registry.get_task("FetchPush", suite="sparse").id == "robotics/FetchPush-v1"
    assert registry.get_task("FetchPush-v4").id == "robotics/FetchPush-v1"
    with pytest.raises(UnknownNameError, match="cheetah-run"):
        registry.get_task("cheeta-run", suite="dmc")


def test_a_task_in_two_suites_is_one_spec() -> None:
    specs, owners = registry.task_index()
    assert owners["dmc/cheetah-run-v1"] == ["dmc", "dmc-easy", "dmc-planet"]
    assert owners["dmc/walker-walk-v1"] == ["dmc", "dmc-planet"]
    for suite in ("dmc-easy", "dmc-planet"):
        assert registry.get_suite(suite).task("cheetah-run") is specs["dmc/cheetah-run-v1"]


def test_runtime_registration_collision_is_an_error() -> None:
    suite = registry.get_suite("classic")
    with pytest.raises(DuplicateNameError, match="viac-bench-tasks"):
        registry.suites.register("classic", suite, package="mine")


def _forget_acme() -> None:
    for name in [m for m in sys.modules if m.startswith("acme")]:
        del sys.modules[name]


def _fresh_registry(monkeypatch: pytest.MonkeyPatch, root) -> None:
    """Install the throwaway distribution at `root` in this process and rescan the entry points."""
    monkeypatch.syspath_prepend(str(root))
    _forget_acme()
    registry.suites.reset()


@pytest.fixture
def restore_suites():
    yield
    _forget_acme()
    registry.suites.reset()


SUITE_MODULE = """
    from viac_bench.contracts import Budget, Normalizer, Suite, TaskSpec
    from viac_bench_tasks._builders import gym_env

    def _suite(name, horizon=200):
        task = TaskSpec(family="classic", name="Pendulum", version=1, upstream_id="Pendulum-v1",
                        builder=gym_env,
                        horizon=horizon, normalizer=Normalizer(-1.0, 0.0, "test"))
        b = Budget(100, 50, 1, 1)
        return Suite(name=name, description="a third party's", tasks=(task,),
                     presets={"paper": b, "quick": b, "smoke": b}, presets_source="test")

    CLASSIC = _suite("classic")
    OTHER = _suite("other-suite", horizon=150)
    NOT_A_SUITE = 42
    MISNAMED = _suite("something-else")
"""


def test_a_builtin_suite_name_stays_the_builtins(tmp_path, monkeypatch, restore_suites) -> None:
    """A third party's `classic` is refused with a warning naming both packages; the built-in keeps the name.
    Chosen by its qualified name, it may not redefine the built-in's task ids (one id, one meaning)."""
    root = make_distribution(
        tmp_path,
        "acme-suites",
        "2.0",
        "[viac_bench.tasks]\nclassic = acme_suites:CLASSIC\n",
        {"acme_suites.py": SUITE_MODULE},
    )
    _fresh_registry(monkeypatch, root)
    with pytest.warns(registry.PluginClashWarning, match=r"suite 'classic' of acme-suites 2.0 .* is refused"):
        suite = registry.get_suite("classic")
    assert registry.suites.entry("classic").provider.package == "viac-bench-tasks"
    assert suite.task("Pendulum").normalizer.source != "test"  # the built-in's, not acme's
    with pytest.raises(DuplicateNameError, match=r"'classic/Pendulum-v1' is defined differently by suite "):
        registry.get_suite("acme-suites/classic")
    assert registry.get_suite("dmc").name == "dmc"  # everything else stays usable


def test_conflicting_task_id_across_suites_names_both(tmp_path, monkeypatch, restore_suites) -> None:
    root = make_distribution(
        tmp_path,
        "acme-suites",
        "2.0",
        "[viac_bench.tasks]\nother-suite = acme_suites:OTHER\n",
        {"acme_suites.py": SUITE_MODULE},
    )
    _fresh_registry(monkeypatch, root)
    with pytest.raises(DuplicateNameError, match=r"classic/Pendulum-v1.*'classic'.*'other-suite'"):
        registry.task_index()


@pytest.mark.parametrize(
    ("value", "needle"),
    [
        ("acme_broken:SUITE", "ZeroDivisionError: division by zero"),
        ("acme_suites:NOT_A_SUITE", "must give a viac_bench.contracts.Suite, got int"),
        ("acme_suites:MISNAMED", "gives a suite named 'something-else'"),
        ("acme_missing:SUITE", "ModuleNotFoundError"),
    ],
)
def test_a_failing_plugin_is_reported_and_isolated(
    tmp_path, monkeypatch, restore_suites, value, needle
) -> None:
    root = make_distribution(
        tmp_path,
        "acme-suites",
        "2.0",
        f"[viac_bench.tasks]\nacme = {value}\n",
        {"acme_suites.py": SUITE_MODULE, "acme_broken.py": "SUITE = 1 / 0\n"},
    )
    _fresh_registry(monkeypatch, root)
    with pytest.raises(PluginLoadError) as err:
        registry.get_suite("acme")
    msg = str(err.value)
    assert "acme-suites 2.0" in msg and needle in msg, msg
    loaded, failed = registry.suites.load_all()
    assert set(failed) == {"acme"} and "dmc" in loaded and "sparse" in loaded


def test_list_shows_a_broken_plugin_and_everything_else(plugin_env) -> None:
    env = plugin_env(
        "acme-broken",
        "0.3",
        "[viac_bench.tasks]\nacme = acme_broken:SUITE\n",
        {"acme_broken.py": "raise ImportError('acme needs libfoo')\n"},
    )
    proc = cli("list", "suites", "--format", "json", env=env)
    assert proc.returncode == 0, proc.stderr
    rows = {r["name"]: r for r in json.loads(proc.stdout)}
    assert rows["acme"]["package"] == "acme-broken" and rows["acme"]["version"] == "0.3"
    assert "acme needs libfoo" in rows["acme"]["status"]
    assert rows["dmc"]["status"] == "ok"
    assert "acme needs libfoo" in proc.stderr  # also warned about


def test_ambiguous_short_name_is_a_usage_error(tmp_path, monkeypatch, restore_suites) -> None:
    module = SUITE_MODULE.replace('family="classic"', 'family="acme"')
    root = make_distribution(
        tmp_path,
        "acme-suites",
        "2.0",
        "[viac_bench.tasks]\nother-suite = acme_suites:OTHER\n",
        {"acme_suites.py": module},
    )
    _fresh_registry(monkeypatch, root)
    with pytest.raises(UsageError, match="ambiguous: acme/Pendulum-v1, classic/Pendulum-v1"):
        registry.get_task("Pendulum")
    assert registry.get_task("Pendulum", suite="classic").id == "classic/Pendulum-v1"


def test_the_cli_starts_without_numpy_torch_or_env_families() -> None:
    seen = _imported_after("import viac_bench.cli.main; viac_bench.cli.main.build_parser()")
    assert not any(seen.values()), seen
