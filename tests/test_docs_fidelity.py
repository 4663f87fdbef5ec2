"""docs/fidelity.md stays true: the defaults it lists are the agents' defaults, every spec it writes parses,
every alias is in it with what it means, and every test it cites as pinning a definition exists."""

from __future__ import annotations

import re

import pytest
from conftest import REPO

from viac_bench.core import agentspec

DOC = (REPO / "docs" / "fidelity.md").read_text()


def test_defaults_are_the_definitions() -> None:
    """The paper's (and TD3's, SAC's) values, as docs/fidelity.md tabulates them."""
    td3 = agentspec.parse("td3").config
    assert (td3.hidden, td3.lr, td3.batch_size, td3.gamma, td3.polyak) == ((256, 256), 3e-4, 256, 0.99, 0.005)
    assert (td3.policy_delay, td3.target_noise, td3.noise_clip, td3.exploration_noise) == (2, 0.2, 0.5, 0.1)
    assert (td3.buffer_size, td3.learning_starts, td3.replay_ratio, td3.precision) == (
        10**6,
        10_000,
        1.0,
        "fp32",
    )
    sac = agentspec.parse("sac").config
    assert (sac.hidden, sac.lr, sac.batch_size, sac.gamma, sac.polyak) == ((256, 256), 3e-4, 256, 0.99, 0.005)
    assert (sac.alpha_init, sac.autotune, sac.target_entropy, sac.learning_starts) == (
        1.0,
        True,
        None,
        10_000,
    )
    assert agentspec.parse("td3+expectile").operator_config.tau == 0.75
    bon = agentspec.parse("td3+bon").operator_config
    assert (bon.n, bon.resample, bon.rank) == (64, False, "fp32")
    assert agentspec.parse("td3+pg").operator_config.k == 1


def test_every_alias_is_documented_with_what_it_means() -> None:
    for name, alias in agentspec.ALIASES.items():
        row = f"| `{name}` | `{alias.expansion}` | `{agentspec.canonical(name)}` |"
        assert row in DOC, f"docs/fidelity.md lacks the row for alias {name}: {row}"


@pytest.mark.parametrize(
    "spec", sorted(set(re.findall(r"`((?:td3|td7|sac|vi-[a-z0-9-]+)(?:[:+][^`\s]*)?)`", DOC)))
)
def test_every_spec_in_the_doc_parses(spec: str) -> None:
    agentspec.parse(spec)


def test_td7_as_the_viac_code_runs_it_learns_from_its_readmes_10000_steps() -> None:
    """The VIAC code's TD7 variant: uniform replay, the checkpoint schedule, learning from the 10,000 env
    steps its README's command gives (the script's default is 5,000); VI-TD7's expectile loss is its mean
    over both critics."""
    spec = "td7:checkpoints=schedule,prioritized=false,learning_starts=10000"
    assert f"`{spec}`" in DOC and f"`{spec}+expectile`" in DOC and "learning_starts=5000" not in DOC
    cfg = agentspec.parse(spec).config
    assert (cfg.checkpoints, cfg.prioritized, cfg.learning_starts) == ("schedule", False, 10_000)
    assert agentspec.parse(f"{spec}+expectile").build(4, 2, 0).critic_loss_over_critics == "mean"


CITED = sorted(set(re.findall(r"`(tests/\w+\.py)::(\w+)`", DOC)))


@pytest.mark.parametrize(("path", "name"), CITED, ids=[f"{p}::{n}" for p, n in CITED])
def test_every_cited_test_exists(path: str, name: str) -> None:
    source = (REPO / path).read_text()
    assert re.search(rf"^def {name}\(", source, re.M), f"{path} has no test {name}"


#: The `quick` budgets whose learning start is 1,000 (docs/fidelity.md, "Learning starts by preset"):
#: every task of these suites, or only the tasks named.
QUICK_AT_1000: dict[str, set[str] | None] = {
    "classic": None,
    "delayed": None,
    "sparse": {"robotics/FetchReach-v1"},
    "multiagent": {
        "pettingzoo/simple_spread-v1",
        "pettingzoo/simple_speaker_listener-v1",
        "pettingzoo/simple_reference-v1",
    },
}


@pytest.mark.parametrize(
    "suite", ["dmc", "dmc-easy", "mujoco", "metaworld", "sparse", "multiagent", "classic", "delayed"]
)
def test_learning_starts_by_preset_are_the_documented_ones(suite: str) -> None:
    """`paper` 10,000 everywhere, `smoke` 500, `quick` 1,000 on the small budgets the table names and the
    paper's 10,000 elsewhere; a budget without its own value runs the agents' default (10,000)."""
    from viac_bench.core import registry

    default = agentspec.parse("td3").config.learning_starts
    assert default == agentspec.parse("sac").config.learning_starts == 10_000
    s = registry.get_suite(suite)
    for task in s.tasks:
        starts = {p: s.budget(p, task).learning_starts for p in ("paper", "quick", "smoke")}
        effective = {p: default if v is None else v for p, v in starts.items()}
        named = QUICK_AT_1000.get(suite, set())
        quick = 1_000 if suite in QUICK_AT_1000 and (named is None or task.id in named) else 10_000
        assert effective == {"paper": 10_000, "quick": quick, "smoke": 500}, task.id
