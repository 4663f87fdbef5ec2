"""The plugin path: an operator registered at run time passes the same checks as the built-ins."""

import dataclasses
from dataclasses import dataclass

import numpy as np
import pytest
import torch

from viac_bench.contracts import AgentPlugin, Budget, OperatorPlugin, check_range
from viac_bench.contracts.errors import UsageError
from viac_bench.core import agentspec, registry
from viac_bench.run.events import EvalRecord
from viac_bench.run.loop import new_state, run_one
from viac_bench.testing import ConformanceError, check_agent, check_operator


@dataclass(frozen=True)
class ShrinkConfig:
    factor: float = 0.5
    """Bootstrap from factor * V(s')."""

    def __post_init__(self) -> None:
        check_range("shrink", "factor", self.factor, 0.0, 1.0)


class Shrink:
    """A toy operator: the plain target's next-state value, scaled down."""

    def __init__(self, config: ShrinkConfig) -> None:
        self.config = config

    def setup(self, model) -> None:
        pass

    @torch.no_grad()
    def next_value(self, model, batch):  # shapes read from the right: [.., 1, B, A] -> [.., B]
        a, logp = model.target_actions(batch.next_obs, 1)
        q = model.target_q(batch.next_obs.unsqueeze(-3), a).min(dim=0).values
        return self.config.factor * model.soft_value(q, logp).squeeze(-2)

    def critic_loss(self, td_error):
        return td_error.square().mean(dim=-1).sum()

    def state_dict(self):
        return {}

    def load_state_dict(self, state) -> None:
        pass


@pytest.fixture
def shrink():
    registry.operators.register(
        "shrink", OperatorPlugin("shrink", ShrinkConfig, Shrink, "toy"), "test-plugin"
    )
    yield
    registry.operators.unregister("shrink")


def test_runtime_operator_passes_the_contract(shrink):
    check_operator("shrink", batch_size=8, updates=4)
    assert agentspec.canonical("sac+shrink:factor=0.25") == "sac+shrink:factor=0.25"
    with pytest.raises(UsageError, match=r"factor=2.0"):
        agentspec.parse("td3+shrink:factor=2")


class LeftAligned(Shrink):
    """The same operator written for [n, B] shapes only (`[0]` takes the first candidate): on an agent with a
    seed axis `[0]` takes the first seed instead, so every seed bootstraps from seed 0's values."""

    @torch.no_grad()
    def next_value(self, model, batch):
        a, logp = model.target_actions(batch.next_obs, 1)
        q = model.target_q(batch.next_obs.unsqueeze(-3), a).min(dim=0).values
        return self.config.factor * model.soft_value(q, logp)[0]


def test_an_operator_that_mixes_seeds_fails_the_contract():
    registry.operators.register(
        "left", OperatorPlugin("left", ShrinkConfig, LeftAligned, "toy"), "test-plugin"
    )
    try:
        with pytest.raises(ConformanceError, match=r"next_value must give a tensor \[2, 8\]"):
            check_operator("left", batch_size=8, updates=2)
    finally:
        registry.operators.unregister("left")


def test_registry_rejects_what_is_not_a_plugin():
    with pytest.raises(TypeError, match="OperatorPlugin"):
        registry.operators.register("junk", object())
    with pytest.raises(TypeError, match="must match"):
        registry.operators.register("junk", OperatorPlugin("other", ShrinkConfig, Shrink, "x"))
    assert "junk" not in registry.operators


def test_run_state_round_trip_resumes_a_run():
    task = registry.get_task("classic/Pendulum-v1")
    spec, budget = "td3:hidden=16x16,batch_size=8", Budget(200, 100, 1, 1, learning_starts=50)
    state = new_state(task, spec, 0, budget)
    first = run_one(task, spec, 0, budget, state=state, train_every=100)
    next(r for r in first if isinstance(r, EvalRecord))  # stop at step 100
    snapshot = state.state_dict()
    assert snapshot["step"] == 100 and snapshot["updates"] == 50

    resumed = new_state(task, spec, 0, budget)
    resumed.load_state_dict(snapshot)
    acts = [
        resumed.agent.act(np.zeros(3, np.float32), False),
        state.agent.act(np.zeros(3, np.float32), False),
    ]
    assert np.array_equal(*acts)
    evals = [r for r in run_one(task, spec, 0, budget, state=resumed) if isinstance(r, EvalRecord)]
    assert [e.step for e in evals] == [200] and evals[0].updates == 150


# --- the checks catch what a plugin author gets wrong, and list every problem ---------------------------


class LeakyShrink(Shrink):
    """Breaks the operator contract: its next value carries a gradient."""

    def __init__(self, config: ShrinkConfig) -> None:
        super().__init__(config)
        self.w = torch.ones((), requires_grad=True)

    def next_value(self, model, batch):
        return super().next_value(model, batch) * self.w


@pytest.fixture
def leaky():
    registry.operators.register(
        "leaky", OperatorPlugin("leaky", ShrinkConfig, LeakyShrink, "toy"), "test-plugin"
    )
    yield
    registry.operators.unregister("leaky")


def test_check_operator_names_every_algorithm_it_fails_with(leaky):
    with pytest.raises(ConformanceError) as err:
        check_operator("leaky:factor=0.5", batch_size=8, updates=2)
    msg = str(err.value)
    assert msg.startswith("operator leaky:factor=0.5 breaks the operator contract:")
    for algo in registry.agents.names():
        assert f"{algo}+leaky: operator.next_value must carry no gradient" in msg, msg


def _agent_plugin(name: str, update):
    from viac_bench_agents.td3 import TD3, TD3Config

    cls = type(f"Broken{name}", (TD3,), {"update": update})
    return AgentPlugin(name, TD3Config, cls, "toy")


@pytest.fixture
def broken_agents():
    from viac_bench_agents.operators import NoneConfig
    from viac_bench_agents.td3 import TD3

    def done_update(self, batch):  # the classic bug: a time limit treated as a terminal state
        done = (batch.terminated + batch.truncated).clamp(max=1.0)
        return TD3.update(self, dataclasses.replace(batch, terminated=done))

    def hookless_update(self, batch):  # skips the operator: the target is built without its hook
        op, self.operator = self.operator, registry.operators.get("none").build(NoneConfig())
        try:
            return TD3.update(self, batch)
        finally:
            self.operator = op

    plugins = {"done-td3": done_update, "hookless-td3": hookless_update}
    for name, update in plugins.items():
        registry.agents.register(name, _agent_plugin(name, update), "test-plugin")
    yield
    for name in plugins:
        registry.agents.unregister(name)


def test_check_agent_catches_a_done_flag_and_a_skipped_operator_hook(broken_agents):
    with pytest.raises(ConformanceError, match="a time-limit truncation must not stop bootstrapping"):
        check_agent("done-td3:hidden=8x8", updates=2)
    with pytest.raises(ConformanceError) as err:
        check_agent("hookless-td3:hidden=8x8+expectile", updates=2)
    msg = str(err.value)
    assert "called operator.next_value 0 time(s)" in msg and "called operator.critic_loss 0 time(s)" in msg


def test_check_agent_reports_a_crash_as_a_problem():
    def crash(self, batch):
        raise RuntimeError("boom")

    registry.agents.register("crash-td3", _agent_plugin("crash-td3", crash), "test-plugin")
    try:
        with pytest.raises(ConformanceError, match="raised RuntimeError: boom"):
            check_agent("crash-td3:hidden=8x8", updates=2)
    finally:
        registry.agents.unregister("crash-td3")
