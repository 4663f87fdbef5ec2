"""Agent spec strings: canonical names, aliases, one-line errors; the `agent` and `list` commands."""

import copy
import json

import pytest

from viac_bench.cli.main import main
from viac_bench.contracts.errors import UsageError
from viac_bench.core import agentspec, registry
from viac_bench.run import plan


@pytest.mark.parametrize(
    ("spec", "canonical"),
    [
        ("td3", "td3"),
        ("td3+none", "td3"),
        ("td3+expectile", "td3+expectile"),
        ("td3+expectile:tau=0.9", "td3+expectile:tau=0.9"),
        ("td3+expectile:tau=0.75", "td3+expectile"),
        ("td3+bon:n=64", "td3+bon"),
        ("td3+bon:n=16", "td3+bon:n=16"),
        ("sac+pg:k=2", "sac+pg:k=2"),
        ("td3:lr=0.001+bon:n=16", "td3:lr=0.001+bon:n=16"),
        ("td3:lr=1e-3+bon:n=16", "td3:lr=0.001+bon:n=16"),
        ("td3:lr=0.0003", "td3"),
        (" td3 : batch_size = 128 , lr = 1e-3 ", "td3:batch_size=128,lr=0.001"),
        ("td3:lr=1e-3,batch_size=128", "td3:batch_size=128,lr=0.001"),
        ("td3:buffer_size=1e5", "td3:buffer_size=100000"),
        ("td3:hidden=400x300", "td3:hidden=400x300"),
        ("sac:autotune=False,target_entropy=-3", "sac:autotune=false,target_entropy=-3.0"),
        ("vi-td3", "td3+expectile"),
        ("vi-sac", "sac+expectile"),
        ("vi-td3:tau=0.9,lr=1e-3", "td3:lr=0.001+expectile:tau=0.9"),
        ("td3+bon:resample=true", "td3+bon:resample=true"),
        ("vi-td3-bon", "td3+bon:resample=true"),
        ("vi-td3-bon:n=16", "td3+bon:n=16,resample=true"),
        ("vi-td3-bon:lr=1e-3,resample=false", "td3:lr=0.001+bon"),
        ("td3:normalize_obs=false+expectile", "td3+expectile"),
        ("vi-td3:normalize_obs=true", "td3:normalize_obs=true+expectile"),
        ("td7:normalize_obs=True", "td7:normalize_obs=true"),
    ],
)
def test_canonical(spec, canonical):
    assert agentspec.canonical(spec) == canonical
    assert agentspec.canonical(canonical) == canonical  # a fixed point


@pytest.mark.parametrize(
    ("spec", "words"),
    [
        ("td3+expectile:tau=1.5", ["tau=1.5", "(0, 1)"]),
        ("td3+expectile:tau=0", ["tau=0.0", "(0, 1)"]),
        ("td3+bon:n=0", ["n=0", ">= 1"]),
        ("sac+pg:k=0", ["k=0", ">= 1"]),
        ("td3:lrr=0.1", ["'lrr'", "lr"]),
        ("td3:lr=abc", ["'abc'", "number"]),
        ("td3:batch_size=1.5", ["'1.5'", "integer"]),
        ("td3:lr=-1", ["lr=-1.0", "> 0"]),
        ("td4", ["'td4'", "td3", "sac"]),
        ("td3+bonn", ["'bonn'", "bon"]),
        ("td3+bon+pg", ["more than one operator"]),
        ("vi-td3+bon", ["vi-td3", "td3+expectile"]),
        ("vi-td3-bon+pg", ["vi-td3-bon", "td3+bon:n=64,resample=true"]),
        ("vi-td3-bon:m=3", ["'m'", "bon option"]),
        ("td3:lr", ["'lr'", "KEY=VALUE"]),
        ("", ["empty"]),
    ],
)
def test_bad_specs_raise_one_line(spec, words):
    with pytest.raises(UsageError) as info:
        agentspec.parse(spec)
    msg = str(info.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg


def test_resolved_lists_every_hyperparameter():
    r = agentspec.parse("td3:lr=1e-3+bon:n=16").resolved()
    assert r["spec"] == "td3:lr=0.001+bon:n=16"
    assert r["algorithm_config"]["lr"] == 0.001 and r["algorithm_config"]["policy_delay"] == 2
    assert r["algorithm_config"]["hidden"] == [256, 256]
    assert r["operator_config"] == {"n": 16, "resample": False, "rank": "fp32"}


def test_cli_agent(capsys):
    assert main(["agent", "vi-td3:tau=0.9", "--format", "json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["spec"] == "td3+expectile:tau=0.9" and out["operator_config"]["tau"] == 0.9
    assert main(["agent", "sac+pg:k=2"]) == 0
    text = capsys.readouterr().out
    assert "sac+pg:k=2" in text and "sac.target_entropy" in text and "pg.k" in text


@pytest.mark.parametrize("spec", ["td3+expectile:tau=1.5", "nope", "td3:x=1"])
def test_cli_agent_bad_spec_exits_2_with_one_line(spec, capsys):
    assert main(["agent", spec]) == 2
    err = capsys.readouterr().err
    assert err.startswith("viac-bench: error: ") and err.count("\n") == 1


def test_aliases_expand_and_the_paper_codes_variant_is_known():
    """An alias carries operator overrides (`vi-td3-bon` is bon with n=64 and resample); only the aliases
    marked as the paper's public code name a variant the leaderboard marks."""
    spec = agentspec.parse("vi-td3-bon")
    assert (spec.algorithm, spec.operator) == ("td3", "bon")
    assert spec.operator_config.n == 64 and spec.operator_config.resample is True
    assert spec.identity() == agentspec.parse("td3+bon:n=64,resample=true").identity()  # same runs, same keys
    assert agentspec.alias_of("vi-td3-bon:n=16")[0] == "vi-td3-bon" and agentspec.alias_of("td3+bon") is None
    assert agentspec.paper_code_alias("td3+bon:resample=true") == "vi-td3-bon"
    assert agentspec.paper_code_alias("td3+bon") is None
    assert agentspec.paper_code_alias("td3+expectile") is None  # vi-td3 is the definition, not a variant
    assert agentspec.paper_code_alias("td3+bon:n=16,resample=true") is None  # not what the code ran


def test_cli_agent_names_the_alias(capsys):
    """In the one canonical form that `list agents` and every table use (n=64 is bon's default)."""
    assert main(["agent", "vi-td3-bon"]) == 0
    text = capsys.readouterr().out
    assert text.startswith("alias      vi-td3-bon = td3+bon:resample=true: ")
    assert main(["list", "agents"]) == 0
    listed = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("vi-td3-bon "))
    assert "= td3+bon:resample=true:" in listed
    assert "spec       td3+bon:resample=true" in text
    assert main(["agent", "vi-td3-bon", "--format", "json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["spec"] == "td3+bon:resample=true" and out["operator_config"]["resample"] is True
    assert out["alias"] == {
        "name": "vi-td3-bon",
        "means": "td3+bon:resample=true",
        "description": agentspec.ALIASES["vi-td3-bon"].description,
        "paper_code": True,
    }
    assert main(["agent", "td3+bon", "--format", "json"]) == 0
    assert "alias" not in json.loads(capsys.readouterr().out)


@pytest.mark.parametrize(("what", "reg"), [("agents", registry.agents), ("operators", registry.operators)])
def test_cli_lists_builtins_with_their_package(what, reg, capsys):
    assert main(["list", what, "--format", "json"]) == 0
    rows = {r["name"]: r for r in json.loads(capsys.readouterr().out)}
    aliases = set(agentspec.ALIASES) if what == "agents" else set()
    assert set(rows) == set(reg.names()) | aliases
    for name in aliases:
        assert rows[name]["status"] == "ok" and rows[name]["package"] == "viac-bench (alias)"
        assert rows[name]["description"].startswith(f"= {agentspec.canonical(name)}: ")
    for name in ("td3", "sac") if what == "agents" else ("none", "expectile", "bon", "pg"):
        assert rows[name]["package"] == "viac-bench-agents" and rows[name]["status"] == "ok"


def test_a_field_added_later_keeps_old_run_keys_at_its_default():
    """`precision` came after runs were stored: at fp32 it is not part of the run's identity (the key of a
    td3 run is what it was before the field existed), bf16 is; `resolved()` (what `viac-bench agent`
    prints) shows it either way."""
    from viac_bench.core import registry

    plain, bf16 = agentspec.parse("td3"), agentspec.parse("td3:precision=bf16")
    assert plain.resolved()["algorithm_config"]["precision"] == "fp32"
    assert "precision" not in plain.identity()["algorithm_config"]
    assert bf16.identity()["algorithm_config"]["precision"] == "bf16"
    classic = registry.get_suite("classic")
    pendulum = classic.task("Pendulum")
    budget = classic.budget("smoke", pendulum)
    keys = [plan.grid("classic", [pendulum], [a], [3], lambda t: budget)[0].key for a in (plain, bf16)]
    assert keys[0] == "bf45e7343b2c2e15"  # the key tests/test_her.py pins from before HER and precision
    assert keys[1] != keys[0]
    # so came `normalize_obs`, for every algorithm (td7's config has its own copy of the field)
    for name in registry.agents.names():
        off, on = (
            agentspec.parse(f"{name}:normalize_obs=false"),
            agentspec.parse(f"{name}:normalize_obs=true"),
        )
        assert "normalize_obs" not in off.identity()["algorithm_config"], name
        assert on.identity()["algorithm_config"]["normalize_obs"] is True, name
    on = agentspec.parse("td3:normalize_obs=true")
    assert plan.grid("classic", [pendulum], [on], [3], lambda t: budget)[0].key != keys[0]


@pytest.mark.parametrize("name", sorted(registry.agents.names()))
def test_build_normalizes_the_observations_of_every_registered_algorithm(name):
    """`normalize_obs=true` is one option of the framework's: the built agent of every algorithm, a third
    party's (the example plugin's ddpg) included, is wrapped, acts, updates and checkpoints through it."""
    import io

    import numpy as np
    import torch

    from viac_bench.envs.multiagent import team_act_dim, team_obs_dim
    from viac_bench.learning.normalization import NormalizedAgent
    from viac_bench.testing import TEST_TEAM, random_batch

    small = "" if name == "td7" else ",hidden=16x16"
    spec = agentspec.parse(f"{name}:normalize_obs=true,batch_size=8{small}")
    team = TEST_TEAM if spec.learns_team else None
    obs_dim, act_dim = (team_obs_dim(team), team_act_dim(team)) if team else (4, 2)
    agent = spec.build(obs_dim, act_dim, 0, team=team)
    assert isinstance(agent, NormalizedAgent) and agent.config is agent.agent.config
    assert not isinstance(agentspec.parse(name).build(obs_dim, act_dim, 0, team=team), NormalizedAgent)
    gen = torch.Generator().manual_seed(0)
    for _ in range(2):
        metrics = agent.update(random_batch(obs_dim, act_dim, 8, gen, team))
        assert all(np.isfinite(v) for v in metrics.values()), metrics
    buf = io.BytesIO()
    torch.save(agent.state_dict(), buf)
    buf.seek(0)
    restored = spec.build(obs_dim, act_dim, 1, team=team)
    restored.load_state_dict(torch.load(buf, weights_only=True))
    obs = (np.random.default_rng(0).standard_normal(obs_dim) * 9).astype(np.float32)
    if team is not None:
        obs[-team.n_agents :] = 1.0  # every agent in play
    assert np.array_equal(agent.act(obs, explore=False), restored.act(obs, explore=False))
    assert agent.obs_stats.count.tolist() == restored.obs_stats.count.tolist() == [16.0]


def test_restate_writes_out_stored_values_that_differ_from_todays_defaults():
    """A run stored when bon ranked in bf16 by default has the canonical name `td3+bon` and `rank: bf16` in
    its config; today that name means the fp32 ranking, so its identity today is `td3+bon:rank=bf16` (what
    `Store.rekey` moves it to, once: readers take the stored name as it is). A field added since the run
    enters the config at today's default; a run of today's definitions restates to itself."""
    bf16 = agentspec.parse("td3+bon:rank=bf16").identity()
    assert agentspec.restate("td3+bon", {**bf16, "spec": "td3+bon"}) == ("td3+bon:rank=bf16", bf16)
    today = agentspec.parse("td3+bon").identity()
    assert agentspec.restate("td3+bon", today) == ("td3+bon", today)
    n16 = agentspec.parse("td3+bon:n=16").identity()
    assert agentspec.restate("td3+bon:n=16", {}) == ("td3+bon:n=16", n16)  # nothing stored to compare
    legacy = copy.deepcopy(n16)
    del legacy["operator_config"]["rank"]  # made before the field existed: today's default stands
    assert agentspec.restate("td3+bon:n=16", legacy) == ("td3+bon:n=16", n16)
    with_her = {**agentspec.parse("td3").identity(), "her": "future"}
    assert agentspec.restate("td3", with_her) == ("td3", with_her)  # the run's own entries stay
