"""The plugin path: an operator registered at run time passes the same checks as the built-ins."""

from dataclasses import dataclass

import numpy as np
import pytest
import torch

from viac_bench import agentspec, registry
from viac_bench.api import Budget, OperatorPlugin, check_range
from viac_bench.errors import UsageError
from viac_bench.loop import EvalRecord, new_state, run_one
from viac_bench.testing import check_operator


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
    def next_value(self, model, batch):
        a, logp = model.target_actions(batch.next_obs, 1)
        q = model.target_q(batch.next_obs.unsqueeze(0), a).min(dim=0).values
        return self.config.factor * model.soft_value(q, logp)[0]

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
