"""The operators' and agents' critic targets against directly written formulas, on small tensors."""

import copy

import numpy as np
import pytest
import torch

from viac_bench.core import agentspec, registry
from viac_bench.envs.multiagent import team_act_dim, team_obs_dim
from viac_bench.learning.targets import td_target
from viac_bench.testing import TEST_TEAM, random_batch

OBS, ACT, B = 4, 2, 16
ALGORITHMS = registry.agents.names()


def _agent(spec: str, seed: int = 0):
    return agentspec.parse(spec).build(OBS, ACT, seed)


def _batch(seed: int = 1, sizes: tuple[int, int] = (OBS, ACT), team=None):
    """Random transitions; with `team`, valid TeamEnv observations with every agent in play."""
    return random_batch(*sizes, B, torch.Generator().manual_seed(seed), team, 0.0)


def _sizes(algo: str) -> tuple[int, int, dict]:
    """Observation and action sizes an algorithm is built for here, and its build keywords: OBS and ACT, or
    for one that learns a team the arrays of `testing.TEST_TEAM`'s TeamEnv."""
    if not agentspec.parse(algo).learns_team:
        return OBS, ACT, {}
    return team_obs_dim(TEST_TEAM), team_act_dim(TEST_TEAM), {"team": TEST_TEAM}


def _plain_mlp(net, x: torch.Tensor, member: int) -> torch.Tensor:
    """The MLP written out with plain matmuls, independent of the batched implementation."""
    n = len(net.weights)
    for i in range(n):
        x = x @ net.weights[i][member] + net.biases[i][member][0]
        if i < n - 1:
            x = torch.relu(x)
    return x


# The built-in td3 and sac, checked against formulas written out here, through their own internals.


def _lead(agent, batch):
    """The batch as a built-in agent's operator sees it inside update: [1, B] (td3 and sac: a seed axis)."""
    return agent.seed_axis.batch(batch)


def _gen(agent):
    """The generator of every random draw of a one-seed built-in agent."""
    return agent.seed_axis.gens[0]


def _trained(spec: str):
    """An agent after a few updates, so targets, optimizer states and the temperature are not at init."""
    agent = _agent(spec)
    with torch.enable_grad():
        for i in range(4):
            agent.update(_batch(100 + i))
    return agent


@torch.no_grad()
def test_none_equals_a_directly_written_td3_target():
    agent, batch = _trained("td3"), _batch()
    state = _gen(agent).get_state()
    ours = td_target(
        batch.reward, batch.terminated, 0.99, agent.operator.next_value(agent, _lead(agent, batch))
    )[0]
    _gen(agent).set_state(state)
    noise = (torch.randn((1, B, ACT), generator=_gen(agent))[0] * 0.2).clamp(-0.5, 0.5)
    a = (torch.tanh(_plain_mlp(agent.actor_target, batch.next_obs, 0)) + noise).clamp(-1, 1)
    x = torch.cat([batch.next_obs, a], -1)
    q = torch.minimum(_plain_mlp(agent.critic_target.net, x, 0), _plain_mlp(agent.critic_target.net, x, 1))[
        :, 0
    ]
    direct = batch.reward + 0.99 * (1 - batch.terminated) * q
    assert torch.allclose(ours, direct, atol=1e-5)


@torch.no_grad()
def test_none_equals_a_directly_written_sac_target():
    agent, batch = _trained("sac"), _batch()
    alpha = agent.log_alpha.exp()
    agent.alpha = alpha
    state = _gen(agent).get_state()
    ours = td_target(
        batch.reward, batch.terminated, 0.99, agent.operator.next_value(agent, _lead(agent, batch))
    )[0]
    _gen(agent).set_state(state)
    mean, log_std = _plain_mlp(agent.actor, batch.next_obs, 0).chunk(2, -1)
    std = log_std.clamp(-20, 2).exp()
    u = mean + std * torch.randn((1, B, ACT), generator=_gen(agent))[0]
    a = torch.tanh(u)
    # the exact tanh correction, log(1 - tanh(u)^2), in float64 (CleanRL's and SB3's add 1e-6 inside the log)
    correction = torch.log(1 - torch.tanh(u.double()).square()).sum(-1)
    logp = torch.distributions.Normal(mean, std).log_prob(u).sum(-1) - correction.float()
    x = torch.cat([batch.next_obs, a], -1)
    q = torch.minimum(_plain_mlp(agent.critic_target.net, x, 0), _plain_mlp(agent.critic_target.net, x, 1))[
        :, 0
    ]
    direct = batch.reward + 0.99 * (1 - batch.terminated) * (q - alpha * logp)
    assert torch.allclose(ours, direct, rtol=0.0, atol=1e-5)  # the 1e-6 form misses it by 7e-5 here


# --- over every registered algorithm: the documented contract only (viac_bench.contracts.ValueModel, Agent)
# ------
#
# These run over third parties' algorithms too, so they use nothing an algorithm does not promise: no
# attribute of the built-ins (their generators, networks, seed axis), no config field beyond the five the
# env loop reads, and tolerances relative to the values' own scale. The operator is called on the batch the
# agent itself handed it inside an update (its own shapes, a leading seed axis or none), through a
# `ValueModel` that records the candidates, so the check needs no control over the agent's random numbers.


class _Recorder:
    """The agent as a `ValueModel`, keeping what `target_actions` gave (and the policy it was given)."""

    def __init__(self, model):
        self.model, self.calls = model, []

    def target_actions(self, next_obs, n, policy=None):
        out = self.model.target_actions(next_obs, n, policy)
        self.calls.append((n, policy, out))
        return out

    def __getattr__(self, name):
        return getattr(self.model, name)


class _Capture:
    """An operator that delegates to `inner` and keeps the model and batch of the last update."""

    def __init__(self, inner):
        self.inner, self.model, self.batch = inner, None, None

    def setup(self, model):
        self.inner.setup(model)

    def next_value(self, model, batch):
        self.model, self.batch = model, batch
        return self.inner.next_value(model, batch)

    def critic_loss(self, td_error):
        return self.inner.critic_loss(td_error)

    def state_dict(self):
        return self.inner.state_dict()

    def load_state_dict(self, state):
        self.inner.load_state_dict(state)


def _captured(spec: str):
    """The agent of `spec` after 4 updates (targets, optimizers and temperatures away from their initial
    values), its operator, and the batch it handed the operator in the last update."""
    parsed = agentspec.parse(spec)
    op = registry.operators.get(parsed.operator).build(parsed.operator_config)
    capture = _Capture(op)
    obs_dim, act_dim, team = _sizes(parsed.algorithm)
    agent = registry.agents.get(parsed.algorithm).build(obs_dim, act_dim, parsed.config, capture, 0, **team)
    with torch.enable_grad():
        for i in range(4):
            agent.update(_batch(100 + i, (obs_dim, act_dim)))
    # the agent itself, or (an independent team learner) its view for the batch's agents in play
    assert capture.model is agent or getattr(capture.model, "learner", None) is agent
    return agent, op, capture.batch


def _candidate_values(model, batch, actions, logp):
    """min over critics of the target Q of each candidate, [*lead, n, B], and its soft value."""
    q = model.target_q(batch.next_obs.unsqueeze(-3), actions).min(dim=0).values
    return q, model.soft_value(q, logp)


def _close(a, b, rtol=1e-5):
    return torch.allclose(a, b, rtol=rtol, atol=rtol * max(1.0, float(b.abs().max())))


@pytest.mark.parametrize("algo", ["td3", "sac"])  # through their generators (td7's: tests/test_td7.py)
@torch.no_grad()
def test_expectile_keeps_the_plain_target_and_weighs_each_critics_squared_error(algo):
    """expectile(tau): the algorithm's own target (the same draws give the same bootstrap as `none`), and the
    critic loss is the sum over critics of mean(|tau - 1[err < 0]| * err^2) (the paper's code: qf1_loss +
    qf2_loss with its expectile_loss)."""
    agent, batch = _trained(f"{algo}+expectile:tau=0.8"), _batch()
    state = _gen(agent).get_state()
    value = agent.operator.next_value(agent, _lead(agent, batch))
    _gen(agent).set_state(state)
    none = registry.operators.get("none")
    assert torch.equal(value, none.build(none.config()).next_value(agent, _lead(agent, batch)))
    err = torch.tensor([[0.5, -1.5, 3.0], [1.0, 2.0, -0.5]])  # [critics, B]
    weights = torch.where(err > 0, 0.8, 0.2)
    direct = sum((weights[c] * err[c].square()).mean() for c in range(2))
    assert torch.isclose(agent.operator.critic_loss(err), direct)


@pytest.mark.parametrize("algo", ALGORITHMS)
@torch.no_grad()
def test_bon_bootstraps_from_the_best_candidate(algo):
    """The paper's definition, exactly: candidates ranked by min(Q1', Q2') in fp32 (the default `rank=fp32`);
    the bootstrap is the soft value (the value itself for a deterministic policy) of the best one."""
    agent, op, batch = _captured(f"{algo}+bon:n=7")
    model = _Recorder(agent)
    value = op.next_value(model, batch)
    ((n, policy, (actions, logp)),) = model.calls
    assert n == 7 and policy is None and actions.shape[-3] == 7
    q, soft = _candidate_values(agent, batch, actions, logp)
    best = soft.gather(-2, q.argmax(dim=-2, keepdim=True)).squeeze(-2)
    assert value.shape == batch.reward.shape and _close(value, best)
    if logp is None:  # a deterministic policy: the max over candidates, never below their mean
        assert bool(torch.all(value >= q.mean(dim=-2) - 1e-6 * max(1.0, float(q.abs().max()))))


@pytest.mark.parametrize("algo", ALGORITHMS)
@torch.no_grad()
def test_bon_ranked_in_bf16_bootstraps_from_the_exact_value_of_a_near_best_candidate(algo):
    """The opt-in `rank=bf16`: the bootstrap is the fp32 value of one of the candidates (never a bf16
    number), and that candidate's min-Q is the best one's up to bf16 rounding (8 mantissa bits)."""
    agent, op, batch = _captured(f"{algo}+bon:n=7,rank=bf16")
    model = _Recorder(agent)
    value = op.next_value(model, batch)
    ((_, _, (actions, logp)),) = model.calls
    q, soft = _candidate_values(agent, batch, actions, logp)  # fp32
    distance = (soft - value.unsqueeze(-2)).abs()
    scale = max(1.0, float(soft.abs().max()))
    assert bool(torch.all(distance.min(dim=-2).values < 1e-5 * scale)), "not the fp32 value of any candidate"
    chosen = distance.argmin(dim=-2, keepdim=True)
    q_chosen, q_best = q.gather(-2, chosen).squeeze(-2), q.max(dim=-2).values
    # bf16 rounds the hidden activations (about unit scale here), not the small Q-values: the tolerance is
    # relative to the larger of |Q| and 1
    assert bool(torch.all(q_chosen >= q_best - 2**-7 * q_best.abs().clamp(min=1.0)))


def _min_target_q(agent, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    x = torch.cat([obs, action], -1)
    return torch.minimum(
        _plain_mlp(agent.critic_target.net, x, 0), _plain_mlp(agent.critic_target.net, x, 1)
    )[..., 0]


@torch.no_grad()
def test_bon_resample_is_the_paper_codes_renoised_best_candidate():
    """The paper's public code (its `sampled_argmax`, here `resample=true`, the alias `vi-td3-bon`): n
    candidates target actor + clipped noise, the best by min(Q1', Q2'), fresh clipped noise added to that
    (already noisy) action and clamped to the bounds, and the bootstrap is min(Q1', Q2') at the re-noised
    action, not the best candidate's own value. Written out with the same draws in the same order."""
    n = 7
    agent, batch = _trained(f"vi-td3-bon:n={n}"), _batch()
    assert agent.operator.config.resample
    state = _gen(agent).get_state()
    value = agent.operator.next_value(agent, _lead(agent, batch))[0]
    _gen(agent).set_state(state)
    mu = torch.tanh(_plain_mlp(agent.actor_target, batch.next_obs, 0))  # [B, A]
    noise = (torch.randn((1, n, B, ACT), generator=_gen(agent))[0] * 0.2).clamp(-0.5, 0.5)
    candidates = (mu + noise).clamp(-1, 1)  # [n, B, A]
    q = _min_target_q(agent, batch.next_obs.expand(n, B, OBS), candidates)  # [n, B]
    best = candidates[q.argmax(dim=0), torch.arange(B)]  # [B, A]
    again = (torch.randn((1, B, ACT), generator=_gen(agent))[0] * 0.2).clamp(-0.5, 0.5)
    direct = _min_target_q(agent, batch.next_obs, (best + again).clamp(-1, 1))
    assert torch.allclose(value, direct, atol=1e-5)
    assert not torch.allclose(value, q.max(dim=0).values, atol=1e-3)  # not the definition's bootstrap


@torch.no_grad()
def test_bon_of_one_is_the_plain_target():
    agent, batch = _trained("td3+bon:n=1"), _batch()
    state = _gen(agent).get_state()
    a = agent.operator.next_value(agent, _lead(agent, batch))
    _gen(agent).set_state(state)
    none = registry.operators.get("none")
    b = none.build(none.config()).next_value(agent, _lead(agent, batch))
    assert torch.allclose(a, b)


@pytest.mark.parametrize("algo", ALGORITHMS)
def test_pg_improves_its_copy_and_leaves_the_actor_alone(algo):
    """pg's k Adam steps lower the improvement loss of its copy below that of the policy it started from,
    bootstrap from the copy, and leave the acting actor, its optimizer and the improvement source alone."""
    agent, op, batch = _captured(f"{algo}+pg:k=5")
    source = [p.detach().clone() for p in agent.improvement_params()]
    opt_before = copy.deepcopy(agent.improvement_optimizer().state_dict())
    assert opt_before["state"], "the acting optimizer should have stepped already"
    obs = np.random.default_rng(0).standard_normal((3, _sizes(algo)[0])).astype(np.float32)
    acts_before = agent.act(obs[0], explore=False)
    state = copy.deepcopy(agent.state_dict())  # with the random generators: one noise for every loss below

    def loss(policy):  # a stochastic policy's loss draws samples: each evaluation from the same state
        with torch.enable_grad():
            out = agent.improvement_loss(policy, batch.obs).item()
        agent.load_state_dict(state)
        return out

    before = loss(source)
    model = _Recorder(agent)
    with torch.no_grad():
        op.next_value(model, batch)  # its first step draws what `loss` drew
    improved = [policy for _, policy, _ in model.calls if policy is not None]
    assert improved, "pg must build the target from its improved copy (target_actions(..., policy=copy))"
    assert np.array_equal(acts_before, agent.act(obs[0], explore=False))
    opt_after = agent.improvement_optimizer().state_dict()
    for k, st in opt_before["state"].items():
        for name, v in st.items():
            assert torch.equal(v, opt_after["state"][k][name]), f"actor optimizer state {k}.{name} changed"
    assert all(torch.equal(x, y) for x, y in zip(source, agent.improvement_params(), strict=True))
    copy_params = [p.detach().clone() for p in improved[-1]]
    agent.load_state_dict(state)
    assert loss(copy_params) < before


@torch.no_grad()
def test_pg_target_is_the_td3_target_of_the_improved_copy():
    """pg's bootstrap: after its k steps, min(Q1', Q2') at the copy's action at s' plus clipped target noise
    (the paper's definition and its code's `policy_gradient`, both with Q1' as the improvement critic)."""
    agent, batch = _trained("td3+pg:k=2"), _batch()
    state = _gen(agent).get_state()
    value = agent.operator.next_value(agent, _lead(agent, batch))[0]
    _gen(agent).set_state(state)
    weights = [p.detach() for p in agent.operator._copy]  # w0, b0, w1, b1, ... as EnsembleMLP.params()
    x, layers = batch.next_obs, len(weights) // 2
    for i in range(layers):
        x = x @ weights[2 * i][0] + weights[2 * i + 1][0][0]
        x = torch.relu(x) if i < layers - 1 else x
    noise = (torch.randn((1, B, ACT), generator=_gen(agent))[0] * 0.2).clamp(-0.5, 0.5)
    direct = _min_target_q(agent, batch.next_obs, (torch.tanh(x) + noise).clamp(-1, 1))
    assert torch.allclose(value, direct, atol=1e-5)
    plain = torch.tanh(_plain_mlp(agent.actor_target, batch.next_obs, 0))
    assert not torch.allclose(value, _min_target_q(agent, batch.next_obs, (plain + noise).clamp(-1, 1)))


@pytest.mark.parametrize("algo", ALGORITHMS)
def test_truncated_bootstraps_terminated_does_not(algo):
    # td7 clips bootstraps to the range of targets seen up to its last target update, [0, 0] before the first
    agent, _, _ = _captured("td7:target_update_every=1" if algo == "td7" else algo)
    obs_dim, act_dim, kwargs = _sizes(algo)
    b = _batch(sizes=(obs_dim, act_dim), team=kwargs.get("team"))
    ones, zeros = torch.ones(B), torch.zeros(B)
    ended = type(b)(b.obs, b.action, b.reward, b.next_obs, terminated=ones, truncated=zeros)
    m = agent.update(ended)
    assert m["target_mean"] == pytest.approx(b.reward.mean().item(), rel=1e-5, abs=1e-6)
    cut = type(b)(b.obs, b.action, b.reward, b.next_obs, terminated=zeros, truncated=ones)
    m = agent.update(cut)
    expected = b.reward.mean().item() + agent.config.gamma * m["bootstrap_mean"]
    assert m["target_mean"] == pytest.approx(expected, rel=1e-5, abs=1e-6)
    assert m["bootstrap_mean"] != 0.0, "a zero bootstrap cannot tell truncation from termination"


@pytest.mark.parametrize("algo", ["td3", "sac"])  # the built-in agents with precision=bf16
def test_pg_steps_under_bf16_autocast_see_the_copy_they_just_moved(algo):
    """Under precision=bf16 the update runs pg inside one autocast region, and autocast caches the bf16
    casts of leaf weights that need grad for the whole region: without clearing that cache, steps 2..k
    of the copy would be computed at the weights of step 1. Each step must equal a step taken in its own
    autocast region."""
    agent, batch = _trained(f"{algo}:precision=bf16+pg:k=3"), _batch()
    batch, op = _lead(agent, batch), agent.operator
    state = _gen(agent).get_state()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        op.next_value(agent, batch)
    in_one_region = [p.detach().clone() for p in op._copy]
    _gen(agent).set_state(state)
    op._reseed()
    for _ in range(3):  # as next_value takes them (backward too under the update's autocast), one region each
        with torch.autocast("cpu", dtype=torch.bfloat16):
            loss = agent.improvement_loss(op._copy, batch.obs)
            op._opt.zero_grad()
            loss.backward()
            op._opt.step()
    assert all(torch.equal(a, b) for a, b in zip(in_one_region, op._copy, strict=True))
