"""Every registered (algorithm, operator) pair keeps the agent contract; every algorithm and every operator
makes a short run through run_one."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from viac_bench.contracts import Budget
from viac_bench.core import agentspec, registry
from viac_bench.run.events import EvalRecord, TrainRecord
from viac_bench.run.loop import discounted_returns, run_one
from viac_bench.testing import check_agent, check_operator

ALGORITHMS, OPERATORS = registry.agents.names(), registry.operators.names()
PAIRS = [(a, o) for a in ALGORITHMS for o in OPERATORS]
#: Each algorithm once and each operator once: the i-th run pairs the i-th of each list, cycling the shorter.
#: A pair's own interplay is the contract check's (every pair); a run checks the env loop around an agent.
RUNS = [
    pytest.param(a, o, id=f"{a}-{o}")
    for a, o in (
        (ALGORITHMS[i % len(ALGORITHMS)], OPERATORS[i % len(OPERATORS)])
        for i in range(max(len(ALGORITHMS), len(OPERATORS)))
    )
]


def _spec(algo: str, op: str, **options: str) -> str:
    """`algo+op` with those of `options` the algorithm's config declares. These tests run over every
    installed algorithm, third parties' too, whose configs promise only the five fields the env loop reads:
    a smaller network (`hidden`) is asked for only where there is such a field."""
    fields = {f.name for f in dataclasses.fields(registry.agents.get(algo).config)}
    given = ",".join(f"{k}={v}" for k, v in options.items() if k in fields)
    return f"{algo}{':' + given if given else ''}+{op}"


def _width(width: int) -> dict[str, str]:
    """Networks `width` wide, under each name a built-in config uses for a width (td3, sac: `hidden`; td7:
    its encoder, critic and actor widths and the embedding size)."""
    names = ("zs_dim", "encoder_hidden", "critic_hidden", "actor_hidden")
    return {"hidden": f"{width}x{width}", **dict.fromkeys(names, str(width))}


@pytest.mark.parametrize(("algo", "op"), PAIRS)
def test_pair_keeps_the_agent_contract(algo, op):
    # The contract's smallest: 4 updates still reach a delayed actor step (td3's policy_delay is 2).
    check_agent(_spec(algo, op, **_width(16)), batch_size=16, updates=4)


def test_check_operator_runs_every_algorithm():
    check_operator("expectile", batch_size=8, updates=4)


@pytest.mark.slow
@pytest.mark.parametrize(("algo", "op"), RUNS)
def test_each_algorithm_and_operator_runs_a_task_through_run_one(algo, op):
    """400 steps, learning from step 150: 250 updates by the end, made every step or, by an agent that defers
    them to its episode ends (td7), at the end of the episode [200, 400). On Pendulum (horizon 200), or for
    an algorithm that learns a team on simple_spread (horizon 25)."""
    spec = _spec(algo, op, **_width(32), batch_size="32")
    team = agentspec.parse(spec).learns_team
    task = registry.get_task("pettingzoo/simple_spread-v1" if team else "classic/Pendulum-v1")
    records = list(
        run_one(task, spec, seed=0, budget=Budget(400, 200, 2, 1, learning_starts=150), train_every=100)
    )
    evals = [r for r in records if isinstance(r, EvalRecord)]
    trains = [r for r in records if isinstance(r, TrainRecord)]
    assert [e.step for e in evals] == [200, 400]
    assert evals[-1].updates == math.floor(250 * agentspec.parse(spec).config.replay_ratio + 1e-9)
    assert len(evals[-1].returns) == 2 and evals[-1].lengths == [task.horizon] * 2
    if team:  # each agent's return beside the team's, whose reduction (mean) of them it is
        agent_returns = np.array(evals[-1].agent_returns)
        assert agent_returns.shape == (2, 3)
        assert np.allclose(agent_returns.mean(axis=1), evals[-1].returns)
    else:
        assert evals[-1].agent_returns is None
    assert evals[-1].successes is None and np.isfinite(evals[-1].q_bias)
    assert np.isfinite(evals[-1].mean_return)
    assert trains[-1].step == 400 and np.isfinite(trains[-1].metrics["critic_loss"])


def test_replay_ratio_is_exact_for_fractions():
    task = registry.get_task("classic/Pendulum-v1")
    spec = "td3:hidden=16x16,batch_size=8,replay_ratio=0.5"
    last = [
        r
        for r in run_one(task, spec, 0, Budget(120, 120, 1, 1, learning_starts=20))
        if isinstance(r, EvalRecord)
    ]
    assert last[-1].updates == 50
    spec = "td3:hidden=16x16,batch_size=8,replay_ratio=3"
    last = [
        r
        for r in run_one(task, spec, 0, Budget(30, 30, 1, 1, learning_starts=20))
        if isinstance(r, EvalRecord)
    ]
    assert last[-1].updates == 30


def test_runs_are_reproducible():
    task = registry.get_task("classic/Pendulum-v1")
    spec = "sac:hidden=16x16,batch_size=8"
    budget = Budget(250, 250, 1, 1, learning_starts=100)
    a = [r for r in run_one(task, spec, 3, budget) if isinstance(r, EvalRecord)][-1]
    b = [r for r in run_one(task, spec, 3, budget) if isinstance(r, EvalRecord)][-1]
    assert a.returns == b.returns and a.q_bias == b.q_bias


def test_discounted_returns():
    assert discounted_returns(np.array([1.0, 2.0, 4.0]), 0.5).tolist() == [3.0, 4.0, 4.0]


@pytest.mark.parametrize("algo", ["td3", "sac"])
def test_bf16_precision_keeps_the_contract_and_tracks_fp32(algo):
    """precision=bf16 autocasts the update's forward passes: the agent contract holds (checkpoints, seeds),
    and 30 updates on the same batches move the critic as fp32 does, to bf16's precision."""
    import torch

    from viac_bench.core import agentspec
    from viac_bench.testing import random_batch

    check_agent(f"{algo}:hidden=16x16,precision=bf16+bon:n=4", batch_size=16, updates=4)
    agents = [agentspec.parse(f"{algo}:hidden=64x64,precision={p}").build(5, 2, 0) for p in ("fp32", "bf16")]
    gen = torch.Generator().manual_seed(1)
    batches = [random_batch(5, 2, 64, gen) for _ in range(30)]
    for agent in agents:
        for b in batches:
            metrics = agent.update(b)
        assert np.isfinite(metrics["critic_loss"])
    obs, act = np.asarray(batches[0].obs), np.asarray(batches[0].action)
    q32, q16 = (a.q_value(obs, act) for a in agents)
    assert q16.dtype == np.float32
    assert not np.array_equal(q16, q32)  # bf16 really ran
    assert np.abs(q16 - q32).max() < 0.05 * max(1.0, np.abs(q32).max()), np.abs(q16 - q32).max()


def test_an_unknown_precision_names_the_valid_ones():
    from viac_bench.contracts import UsageError
    from viac_bench.core import agentspec

    with pytest.raises(UsageError, match=r"precision='fp16'.*valid: fp32, bf16"):
        agentspec.parse("td3:precision=fp16")


@pytest.mark.parametrize("batch", [256, 100])
def test_sac_temperature_gradient_is_autograds_bitwise(batch):
    """SAC sets log_alpha's gradient by hand (no backward pass for one scalar per seed): it must be the
    gradient autograd gives for the temperature loss, to the last bit, for any batch size."""
    agent = agentspec.parse("sac").build(5, 2, [0, 1, 2], None)
    with torch.no_grad():
        agent.log_alpha.copy_(torch.tensor([-0.3, 0.1, -2.0]))
    logp = torch.randn(3, batch, generator=torch.Generator().manual_seed(batch)) * 3.0
    loss = agent._temperature_grad(logp, None)  # sac reads no batch (isac: its agents in play)
    mine = agent.log_alpha.grad.clone()
    agent.log_alpha.grad = None
    theirs = -(agent.log_alpha.reshape(3, 1) * (logp + agent.target_entropy)).mean(dim=-1)
    theirs.sum().backward()
    assert torch.equal(mine, agent.log_alpha.grad)
    assert torch.equal(loss, theirs.detach())
