"""Observation normalization (`normalize_obs`, viac_bench.learning.normalization): the statistics against
numpy's,
batched seeds against each seed alone, exact resume, every algorithm and operator training on normalized
tensors, relabeled goals normalized as acting normalizes a goal, the option in specs, the CLI and the sparse
suite's comparison, and its bad values."""

from __future__ import annotations

import io
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import cli

from viac_bench.contracts import Batch, Budget, Normalizer, TaskSpec
from viac_bench.contracts.errors import UsageError
from viac_bench.core import agentspec, registry
from viac_bench.envs.multiagent import team_act_dim, team_obs_dim
from viac_bench.learning.buffer import stack_batches
from viac_bench.learning.hyperparameters import OffPolicyConfig
from viac_bench.learning.normalization import CLIP, CLIP_OBS, EPS, NormalizedAgent
from viac_bench.run import loop
from viac_bench.testing import TEST_TEAM, random_batch

SMALL = "hidden=32x32,batch_size=16"
OBS, ACT = 5, 2


def _batch(gen: torch.Generator, scale: float = 60.0, offset: float = 40.0) -> Batch:
    """A random batch whose observations are far from unit scale, a few past the +-200 clip."""
    b = random_batch(OBS, ACT, 16, gen)
    obs = b.obs * scale + offset
    obs[0, 0] = 500.0  # clipped to 200 before it is counted
    return Batch(obs, b.action, b.reward, b.next_obs * scale + offset, b.terminated, b.truncated)


def _numpy_stats(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x = np.clip(rows.astype(np.float64), -CLIP_OBS, CLIP_OBS)
    return x.mean(axis=0), np.sqrt(np.maximum(EPS**2, x.var(axis=0)))


def test_the_statistics_of_each_seed_are_numpys_over_its_own_rows() -> None:
    agent = agentspec.parse(f"td3:normalize_obs=true,{SMALL}").build(OBS, ACT, [0, 1])
    assert isinstance(agent, NormalizedAgent)
    gen = torch.Generator().manual_seed(3)
    seen: list[list[np.ndarray]] = [[], []]
    for _ in range(3):
        per_seed = [_batch(gen), _batch(gen, scale=0.001, offset=-7.0)]  # seed 1: std below eps
        agent.update(stack_batches(per_seed))
        for k, b in enumerate(per_seed):
            seen[k].append(b.obs.numpy())
    for k in range(2):
        mean, std = _numpy_stats(np.concatenate(seen[k]))
        np.testing.assert_allclose(agent.obs_stats.mean[k].numpy(), mean, rtol=1e-6)
        np.testing.assert_allclose(agent.obs_stats.std[k].numpy(), std, rtol=1e-5)
    assert agent.obs_stats.count.tolist() == [48.0, 48.0]
    # what the agent acts on: numpy's formula, clipped to +-5
    obs = np.array([[1e3, 0, 40, 90, -50], [-7, -7.001, 0, 1, 2]], np.float32)
    want = np.stack(
        [
            np.clip(
                (np.clip(obs[k], -200, 200) - _numpy_stats(np.concatenate(seen[k]))[0])
                / _numpy_stats(np.concatenate(seen[k]))[1],
                -CLIP,
                CLIP,
            )
            for k in range(2)
        ]
    )
    got = agent.normalize_observations(torch.from_numpy(obs)).numpy()
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-4)  # float32 subtraction
    assert got[1, 2] == CLIP and np.abs(got).max() <= CLIP  # (0 + 7) / 0.01 clipped


def test_before_any_update_only_the_clips_apply() -> None:
    agent = agentspec.parse(f"sac:normalize_obs=true,{SMALL}").build(OBS, ACT, 0)
    x = torch.tensor([0.5, -3.0, 7.0, 300.0, -1.0])
    assert agent.normalize_observations(x).tolist() == [0.5, -3.0, 5.0, 5.0, -1.0]


def test_batched_seeds_keep_exactly_the_statistics_each_seed_keeps_alone() -> None:
    spec = agentspec.parse(f"td3:normalize_obs=true,{SMALL}+expectile")
    batched, singles = spec.build(OBS, ACT, [0, 1]), [spec.build(OBS, ACT, s) for s in (0, 1)]
    gen = torch.Generator().manual_seed(0)
    for _ in range(4):
        per_seed = [_batch(gen), _batch(gen, scale=5.0)]
        m = batched.update(stack_batches(per_seed))
        for k, (single, b) in enumerate(zip(singles, per_seed, strict=True)):
            mk = single.update(b)
            assert all(np.isclose(m[n][k], v, rtol=1e-4, atol=1e-5) for n, v in mk.items()), (k, m, mk)
    obs = np.random.default_rng(0).normal(30, 20, (2, OBS)).astype(np.float32)
    for k, single in enumerate(singles):
        for name in ("sum", "sumsq", "count"):
            assert torch.equal(getattr(batched.obs_stats, name)[k], getattr(single.obs_stats, name)[0])
        assert np.allclose(batched.act(obs, explore=False)[k], single.act(obs[k], explore=False), atol=1e-5)


class _FixedStart(gym.Wrapper):
    """Every episode starts from the same state: a resumed run's fresh episode is the uninterrupted one's."""

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        return self.env.reset(seed=0)


def _fixed_pendulum(spec: TaskSpec, seed: int) -> gym.Env:
    return _FixedStart(gym.make("Pendulum-v1", max_episode_steps=spec.horizon, disable_env_checker=True))


def test_a_run_killed_and_resumed_stores_the_numbers_of_one_that_ran_through() -> None:
    task = TaskSpec(
        family="test",
        name="FixedPendulum",
        version=1,
        upstream_id="Pendulum-v1",
        builder=_fixed_pendulum,
        horizon=100,
        normalizer=Normalizer(-1500.0, 0.0, "test"),
    )
    spec = f"td3:normalize_obs=true,{SMALL}"
    budget = Budget(400, 100, 1, 1, learning_starts=100)
    whole = [r for r in loop.run_one(task, spec, 0, budget) if isinstance(r, loop.EvalRecord)]
    st = loop.new_state(task, spec, 0, budget)
    for r in loop.run_one(task, spec, 0, budget, state=st):
        if isinstance(r, loop.EvalRecord) and r.step == 200:  # an episode boundary: the envs restart here
            break
    buf = io.BytesIO()
    torch.save(st.state_dict(), buf)
    buf.seek(0)
    resumed = loop.new_state(task, spec, 0, budget)
    resumed.load_state_dict(torch.load(buf, weights_only=True))
    assert torch.equal(resumed.agent.obs_stats.sum, st.agent.obs_stats.sum)
    rest = [r for r in loop.run_one(task, spec, 0, budget, state=resumed) if isinstance(r, loop.EvalRecord)]
    assert [(r.step, r.returns, r.q_bias) for r in whole[2:]] == [(r.step, r.returns, r.q_bias) for r in rest]
    assert whole[-1].updates == rest[-1].updates == 300
    # a checkpoint made without normalization cannot silently start empty statistics
    plain = loop.new_state(task, f"td3:{SMALL}", 0, budget)
    with pytest.raises(UsageError, match="holds no observation statistics"):
        resumed.agent.load_state_dict(plain.agent.state_dict())


class _Spy:
    """Stands in for a ValueModel method of the wrapped agent and records the observations the operator
    passes it (argument `at`)."""

    def __init__(self, method: Any, at: int) -> None:
        self.method, self.at, self.seen = method, at, []

    def __call__(self, *args: Any) -> Any:
        self.seen.append(args[self.at].detach().clone())
        return self.method(*args)


@pytest.mark.parametrize(
    "spec",
    ["td3+bon:n=4", "sac+expectile", "td3+pg:k=2", "td7+expectile", "matd3+bon:n=4", "itd3+pg"],
)
def test_every_operator_trains_on_normalized_tensors(spec: str) -> None:
    algo, _, op = spec.partition("+")
    extra = "" if algo == "td7" else f",{SMALL}"
    parsed = agentspec.parse(f"{algo}:normalize_obs=true{extra}+{op}")
    team = TEST_TEAM if parsed.learns_team else None
    obs_dim, act_dim = (team_obs_dim(team), team_act_dim(team)) if team else (OBS, ACT)
    mask = team.n_agents if team else 0  # a team's in-play mask: the last entries, left as they are
    agent = parsed.build(obs_dim, act_dim, 0, team=team)
    # what the operator reads the observations through: pg's policy loss on s, the others' actions at s'
    method, at, field = ("improvement_loss", 1, "obs") if op == "pg" else ("target_actions", 0, "next_obs")
    spy = _Spy(getattr(agent.agent, method), at)
    setattr(agent.agent, method, spy)
    gen = torch.Generator().manual_seed(1)
    for _ in range(3):
        b = random_batch(obs_dim, act_dim, 16, gen, team)
        scaled = {  # far from unit scale, so that normalized and raw differ
            name: torch.cat([x[:, : obs_dim - mask] * 50 + 20, x[:, obs_dim - mask :]], dim=1)
            for name, x in (("obs", b.obs), ("next_obs", b.next_obs))
        }
        b = Batch(scaled["obs"], b.action, b.reward, scaled["next_obs"], b.terminated, b.truncated)
        metrics = agent.update(b)
        assert all(np.isfinite(v) for v in metrics.values()), metrics
    assert spy.seen, f"{spec}: the operator never called {method}"
    raw, seen = getattr(b, field), spy.seen[-1]
    assert seen.abs().max() <= CLIP
    if team is None:  # td3 and sac read it as [S, B, obs], td7 as [B, obs]
        torch.testing.assert_close(seen.reshape(raw.shape), agent.normalize_observations(raw))
    else:  # matd3's joint rows, itd3's agent rows: the in-play mask came through exactly
        normalized = agent.normalize_observations(raw)
        assert torch.equal(normalized[:, -mask:], raw[:, -mask:])
        absent = normalized[:, : obs_dim - mask].reshape(16, team.n_agents, -1)[raw[:, -mask:] == 0]
        assert absent.numel() and torch.equal(absent, torch.zeros_like(absent))  # out of play: a zero row


def test_a_relabeled_goal_is_normalized_as_acting_normalizes_that_goal() -> None:
    task = registry.get_task("robotics/FetchReach-v1")
    spec = f"td3:normalize_obs=true,{SMALL}"
    budget = Budget(150, 150, 1, 1, learning_starts=100)
    st = loop.new_state(task, spec, 0, budget, "future")
    for _ in loop.run_one(task, spec, 0, budget, state=st):
        pass
    wrapper = st.agent
    assert isinstance(wrapper, NormalizedAgent) and wrapper.obs_stats.count[0] == 50 * 16
    batch = st.sample(64)
    sampler = st.her
    assert sampler is not None
    goals = sampler.goal_slice  # the desired goal's entries of the flat observation
    _, desired = st.buffer.goals(torch.arange(st.buffer.size))
    relabeled = [i for i in range(64) if not (desired == batch.obs[i, goals]).all(dim=1).any()]
    assert relabeled, "the sample holds no relabeled goal"
    inner = wrapper.agent
    received: dict[str, Any] = {}

    def update(b: Batch) -> dict[str, Any]:
        received["batch"] = b
        return dict(type(inner).update(inner, b))

    def act(obs: np.ndarray, explore: bool) -> np.ndarray:
        received["obs"] = obs
        return np.asarray(type(inner).act(inner, obs, explore))

    inner.update, inner.act = update, act
    wrapper.update(batch)
    i = relabeled[0]
    wrapper.act(batch.obs[i].numpy(), explore=False)  # the same state and goal, as acting would see them
    assert not np.array_equal(received["obs"], batch.obs[i].numpy())  # normalized, not raw
    np.testing.assert_array_equal(received["obs"][goals], received["batch"].obs[i, goals].numpy())
    np.testing.assert_array_equal(received["obs"], received["batch"].obs[i].numpy())


def test_the_option_is_in_the_canonical_spec_the_identity_and_the_cli() -> None:
    on = agentspec.parse("td3:normalize_obs=yes+expectile")
    assert on.canonical == "td3:normalize_obs=true+expectile"
    assert on.identity()["algorithm_config"]["normalize_obs"] is True
    off = agentspec.parse("td3:normalize_obs=false+expectile")
    assert off.canonical == "td3+expectile" and "normalize_obs" not in off.identity()["algorithm_config"]
    assert off.resolved()["algorithm_config"]["normalize_obs"] is False
    assert agentspec.canonical("td7:normalize_obs=1") == "td7:normalize_obs=true"
    assert not isinstance(agentspec.parse("td7").build(4, 2, 0), NormalizedAgent)
    result = cli("agent", "sac:normalize_obs=true+pg")
    assert result.returncode == 0, result.stderr
    assert "spec       sac:normalize_obs=true+pg" in result.stdout
    assert any(line.split() == ["sac.normalize_obs", "true"] for line in result.stdout.splitlines())


def test_a_bad_value_is_one_line_and_exit_2() -> None:
    result = cli("agent", "td3:normalize_obs=maybe")
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "normalize_obs='maybe' is not a boolean (true or false)" in lines[0], lines
    with pytest.raises(UsageError, match=r"^td3: normalize_obs='yes' is not a boolean; valid: true, false$"):
        registry.agents.get("td3").config(normalize_obs="yes")
    with pytest.raises(UsageError, match="offpolicy: normalize_obs=1 is not a boolean"):
        OffPolicyConfig(normalize_obs=1)  # type: ignore[arg-type]


def test_the_sparse_suites_comparison_normalizes_and_named_agents_keep_their_own() -> None:
    sparse = registry.get_suite("sparse")
    for preset in sparse.presets:
        specs = [agentspec.parse(a) for a in sparse.comparison(preset)]
        assert specs and all(s.config.normalize_obs for s in specs), preset
    assert [agentspec.parse(a).canonical for a in sparse.default_agents][:3] == [
        "td3:normalize_obs=true",
        "td3:normalize_obs=true+expectile",
        "td3:normalize_obs=true+bon",
    ]
    for name in registry.suites.names():
        if name != "sparse":
            assert not any(
                agentspec.parse(a).config.normalize_obs for a in registry.get_suite(name).default_agents
            )
