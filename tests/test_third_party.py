"""What a third-party plugin author meets, with a throwaway distribution `acme-plugin` installed for real (a
*.dist-info with entry points on sys.path, found by importlib.metadata as pip's would be).

It registers `td3`, a name the built-in viac-bench-agents has: the built-in keeps it (every suite's default
comparison still runs the real TD3), acme's is refused with one warning naming both packages, and both run
side by side when acme's is named `acme-plugin/td3`. It also registers `acme-mini`, an algorithm written to
the documented contract only (no attribute or config field the contract does not promise): viac-bench's own
registry-driven test modules must pass on it. Two broken variants of it, registered for a test with
`viac_bench.testing.registered`, show what `check_agent` says.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
from conftest import REPO, cli, make_distribution

from viac_bench.contracts import AgentPlugin, OperatorPlugin
from viac_bench.contracts.errors import DuplicateNameError, UnknownNameError
from viac_bench.core import agentspec, registry
from viac_bench.core.registry import PluginClashWarning
from viac_bench.testing import ConformanceError, check_agent, names, registered

DOC = (REPO / "docs" / "plugins.md").read_text()
_MINI = re.search(r"<!-- checked-example: agent -->\n```python\n(.*?)```", DOC, re.S)
assert _MINI is not None
# The guide's minimal algorithm, with its generator under a name the built-ins do not use (a test that reads
# `agent.gen` would fail on it) and no `hidden` field (a test that sets one would fail).
ACME = (
    _MINI.group(1).replace("self.gen", "self.noise_source")
    + '''

MINI = AgentPlugin("acme-mini", MiniConfig, Mini, "acme's small agent")
TD3 = AgentPlugin("td3", MiniConfig, Mini, "acme's own td3: a linear actor")


class Forgetful(Mini):
    """Checkpoints without its optimizers' state: a restored agent steps differently."""

    def state_dict(self):
        state = super().state_dict()
        del state["actor_opt"], state["critic_opt"]
        return state

    def load_state_dict(self, state):
        mine = {"actor_opt": self.actor_opt.state_dict(), "critic_opt": self.critic_opt.state_dict()}
        super().load_state_dict({**state, **mine})


class Wide:
    """An operator whose next value is [B, 1] instead of [B]: the TD target broadcasts it to [B, B]."""

    def __init__(self, config):
        pass

    def setup(self, model):
        pass

    @torch.no_grad()
    def next_value(self, model, batch):
        actions, logp = model.target_actions(batch.next_obs, 1)
        q = model.target_q(batch.next_obs.unsqueeze(-3), actions).min(dim=0).values  # [1, B]
        return model.soft_value(q, logp).transpose(-1, -2)  # [B, 1]: the bug

    def critic_loss(self, td_error):
        return td_error.square().mean()

    def state_dict(self):
        return {}

    def load_state_dict(self, state):
        pass


@dataclass(frozen=True)
class WideConfig:
    pass
'''
)
ENTRY_POINTS = """
    [viac_bench.agents]
    td3 = acme_plugin:TD3
    acme-mini = acme_plugin:MINI
"""


@pytest.fixture
def acme_root(tmp_path: Path) -> Path:
    return make_distribution(tmp_path / "site", "acme-plugin", "1.0", ENTRY_POINTS, {"acme_plugin.py": ACME})


@pytest.fixture
def acme(acme_root: Path, monkeypatch: pytest.MonkeyPatch):
    """acme-plugin installed in this process: on sys.path, the registries rescanned."""
    monkeypatch.syspath_prepend(str(acme_root))
    monkeypatch.delitem(sys.modules, "acme_plugin", raising=False)
    registry.agents.reset()
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        registry.agents.names()
    yield [w for w in seen if issubclass(w.category, PluginClashWarning)]
    registry.agents.reset()
    sys.modules.pop("acme_plugin", None)


@pytest.fixture
def acme_env(acme_root: Path) -> dict[str, str]:
    import os

    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(acme_root), env.get("PYTHONPATH", "")]))
    return env


# --- a clash with a built-in name -----------------------------------------------------------------------


def test_the_builtin_keeps_its_name_and_the_clash_is_one_warning_naming_both(acme) -> None:
    (warning,) = acme
    msg = str(warning.message)
    assert "'td3' of acme-plugin 1.0 (acme_plugin:TD3) is refused" in msg
    assert "viac-bench-agents" in msg and "'acme-plugin/td3'" in msg
    builtin = registry.agents.get("td3")
    assert registry.agents.entry("td3").provider.package == "viac-bench-agents"
    assert builtin.build.target == "viac_bench_agents.td3:TD3"
    mine = registry.agents.get("acme-plugin/td3")
    assert mine.build.__module__ == "acme_plugin" and mine is not builtin
    assert registry.agents.get("acme_plugin/td3") is mine  # package names compare as pip compares them


def test_both_are_distinct_agents_with_distinct_names(acme) -> None:
    ours, theirs = agentspec.parse("td3+bon:n=4"), agentspec.parse("acme-plugin/td3+bon:n=4")
    assert ours.canonical == "td3+bon:n=4" and theirs.canonical == "acme-plugin/td3+bon:n=4"
    assert type(theirs.build(3, 1, 0)).__name__ == "Mini"
    assert ours.identity() != theirs.identity()  # so their runs get different keys
    with pytest.raises(UnknownNameError, match="acme-plugin/td3"):
        registry.agents.get("other-plugin/td3")


@pytest.mark.slow
def test_the_cli_warns_once_lists_both_and_runs_both(acme_env: dict[str, str], tmp_path: Path) -> None:
    proc = cli("list", "agents", "--format", "json", env=acme_env)
    assert proc.returncode == 0, proc.stderr
    warned = [ln for ln in proc.stderr.splitlines() if "refused" in ln]
    assert len(warned) == 1 and warned[0].startswith("viac-bench: warning: agent 'td3' of acme-plugin 1.0")
    rows = {r["name"]: r for r in json.loads(proc.stdout)}
    assert rows["td3"]["package"] == "viac-bench-agents" and rows["td3"]["status"] == "ok"
    assert rows["acme-plugin/td3"]["package"] == "acme-plugin" and rows["acme-plugin/td3"]["status"] == "ok"
    assert rows["viac-bench-agents/td3"]["status"] == "ok"

    store = tmp_path / "results.db"
    # fmt: off
    proc = cli("run", "--suite", "classic", "--tasks", "Pendulum", "--agents", "td3:hidden=16x16",
               "acme-plugin/td3", "--seeds", "1", "--steps", "300", "--eval-every", "300",
               "--eval-episodes", "1", "--learning-starts", "100", "--workers", "1", "--no-probe",
               "--store", str(store), env=acme_env)
    # fmt: on
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "summary: 2 completed, 0 failed" in proc.stdout
    assert len([ln for ln in proc.stderr.splitlines() if "refused" in ln]) == 1  # workers do not repeat it
    rows = json.loads(cli("results", "--store", str(store), "--format", "json", env=acme_env).stdout)
    assert {r["agent"] for r in rows} == {"td3:hidden=16x16", "acme-plugin/td3"}


def test_two_third_parties_with_one_name_are_an_error_that_says_how_to_choose(
    acme_root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    other = make_distribution(
        acme_root.parent / "other",
        "zeta-plugin",
        "2.0",
        "[viac_bench.agents]\nacme-mini = acme_plugin:MINI\n",
        {},
    )
    monkeypatch.syspath_prepend(str(acme_root))
    monkeypatch.syspath_prepend(str(other))
    registry.agents.reset()
    try:
        with pytest.raises(DuplicateNameError) as err:
            registry.agents.get("acme-mini")
        msg = str(err.value)
        assert "acme-plugin 1.0" in msg and "zeta-plugin 2.0" in msg
        assert "name one: 'acme-plugin/acme-mini', 'zeta-plugin/acme-mini'" in msg
        assert registry.agents.get("zeta-plugin/acme-mini").name == "acme-mini"
    finally:
        registry.agents.reset()
        sys.modules.pop("acme_plugin", None)


# --- the checks: what fails, with which message; and what passes ----------------------------------------


def test_a_plugin_registers_variants_for_a_test_with_the_testing_helper(acme) -> None:
    import acme_plugin

    plugin = AgentPlugin("acme-forgetful", acme_plugin.MiniConfig, acme_plugin.Forgetful, "broken")
    with registered(plugin, "acme-tests") as name:
        assert name == "acme-forgetful" and name in names("agents")
        assert registry.agents.entry(name).provider.package == "acme-tests"
        with pytest.raises(ConformanceError) as err:
            check_agent(name, updates=3)
    assert "acme-forgetful" not in names("agents")  # gone after the block
    msg = str(err.value)
    first = r"after load_state_dict, update 0 differs first in '\w+': [-\d.e]+ vs [-\d.e]+"
    assert re.search(first, msg), msg
    assert "the usual cause: state_dict() leaves out an optimizer's state or a random generator's" in msg


def test_check_agent_catches_a_next_value_shape_that_broadcasting_hides(acme) -> None:
    import acme_plugin

    wide = OperatorPlugin("acme-wide", acme_plugin.WideConfig, acme_plugin.Wide, "broken")
    with registered(wide), pytest.raises(ConformanceError) as err:
        check_agent("acme-mini+acme-wide", updates=2)
    assert "operator.next_value gave shape [32, 1] for a batch whose reward is [32]" in str(err.value)


@pytest.mark.slow
def test_viac_bench_registry_driven_tests_pass_on_a_contract_only_plugin(acme_env: dict[str, str]) -> None:
    """The test modules that run over every installed plugin, run with acme installed, on acme's algorithm:
    they must use nothing but the documented contract, and tolerances of the values' own scale."""
    modules = ["tests/test_agents.py", "tests/test_operators.py", "examples/plugin-agent/tests"]
    # `-n 0`: in this one process (the few selected tests do not pay for starting test workers)
    pytest_args = ["-q", "-n", "0", "-p", "no:cacheprovider", "-k", "acme-mini", *modules]
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", *pytest_args],
        cwd=REPO,
        env=acme_env,
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    passed = int(re.search(r"(\d+) passed", proc.stdout).group(1))  # type: ignore[union-attr]
    # test_agents: the contract with each operator and one run; test_operators: four tests per algorithm
    assert passed >= len(names("operators")) + 1 + 4, proc.stdout[-2000:]
