"""The example plugin's own tests: viac-bench's conformance checks on its suite, algorithm and operator, and
the math of each on small hand-checkable cases. They run against the installed distribution, so they also
prove that the entry points register what the modules define."""

from __future__ import annotations

import os

from viac_bench.envs import make_env

# Set here, not in a conftest.py: viac-bench's own pytest collects this folder too, and a second top-level
# `conftest` module would shadow tests/conftest.py. Headless MuJoCo must be chosen before mujoco's import.
os.environ.setdefault("MUJOCO_GL", "egl")

import math
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from viac_bench_example.ddpg import DDPG
from viac_bench_example.delayed import DELAY, SUITE
from viac_bench_example.delayed_reward import DelayedReward
from viac_bench_example.softmax import softmax_bootstrap

from viac_bench.core import registry
from viac_bench.testing import build_agent, check_agent, check_operator, check_suite, names, random_batch

torch.set_num_threads(1)  # small tensors: one intra-op thread is faster and keeps shared machines usable


def test_entry_points_register_the_modules_objects() -> None:
    assert registry.get_suite("delayed") is SUITE
    assert registry.agents.get("ddpg").build is DDPG
    for reg, name in (
        (registry.suites, "delayed"),
        (registry.agents, "ddpg"),
        (registry.operators, "softmax"),
    ):
        assert reg.entry(name).provider.package == "viac-bench-example-plugin"


# --- conformance: what viac-bench promises about every task, agent and operator ------------------------


def test_delayed_suite_conforms() -> None:
    check_suite(SUITE)


@pytest.mark.parametrize("operator", names("operators"))
def test_ddpg_conforms_with_every_operator(operator: str) -> None:
    check_agent(f"ddpg:hidden=32x32+{operator}")


def test_softmax_conforms_with_every_algorithm() -> None:
    check_operator("softmax:n=4", batch_size=16, updates=4)


# --- delayed rewards ------------------------------------------------------------------------------------


class _Counter(gym.Env):
    """Reward t + 1 at step t; terminates after `length` steps."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self, length: int) -> None:
        self.length, self.t = length, 0

    def reset(self, *, seed: int | None = None, options: Any = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, np.float32), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.t += 1
        return np.zeros(1, np.float32), float(self.t), self.t == self.length, False, {}


def test_rewards_are_paid_every_delay_steps_and_at_episode_end() -> None:
    env = DelayedReward(_Counter(23), delay=10)
    for _ in range(2):  # a reset forgets what the previous episode withheld
        env.reset()
        paid = [env.step(np.zeros(1))[1] for _ in range(23)]
        expected = [0.0] * 23
        expected[9], expected[19], expected[22] = sum(range(1, 11)), sum(range(11, 21)), 21 + 22 + 23
        assert paid == expected
        assert sum(paid) == sum(range(1, 24))


def test_delayed_pendulum_returns_equal_the_undelayed_ones() -> None:
    spec = SUITE.task("Pendulum")
    assert spec.id == "delayed/Pendulum-v1" and spec.kwargs["delay"] == DELAY == 10
    delayed, plain = make_env(spec, 3), gym.make("Pendulum-v1", max_episode_steps=spec.horizon)
    delayed.reset(), plain.reset(seed=3)
    rng = np.random.default_rng(0)
    got, want = [], []
    for _ in range(spec.horizon):
        a = rng.uniform(-1, 1, 1).astype(np.float32)
        got.append(delayed.step(a)[1])
        want.append(float(plain.step(2.0 * a)[1]))  # the task interface maps [-1, 1] onto Pendulum's [-2, 2]
    assert [i for i, r in enumerate(got) if r != 0] == list(range(DELAY - 1, spec.horizon, DELAY))
    assert sum(got) == pytest.approx(sum(want), rel=1e-9)


def test_normalizers_are_the_undelayed_tasks() -> None:
    if "classic" not in registry.suites:
        pytest.skip("viac-bench-tasks (the classic suite) is not installed")
    for task in SUITE.tasks:
        classic = registry.get_suite("classic").task(task.name)
        assert (task.normalizer.low, task.normalizer.high) == (
            classic.normalizer.low,
            classic.normalizer.high,
        )
        assert (task.upstream_id, task.horizon) == (classic.upstream_id, classic.horizon)


# --- softmax --------------------------------------------------------------------------------------------


def test_softmax_bootstrap_by_hand() -> None:
    q = torch.tensor([[1.0], [2.0], [3.0]])  # three candidates of one state
    assert softmax_bootstrap(q, q, 0.0).item() == pytest.approx(2.0)  # beta = 0: the mean
    assert softmax_bootstrap(q, q, math.inf).item() == 3.0  # beta = inf: the best
    # beta = ln 2: weights 2^q / sum = (2, 4, 8) / 14
    assert softmax_bootstrap(q, q, math.log(2.0)).item() == pytest.approx((2 + 8 + 24) / 14)
    values = torch.tensor(
        [[10.0], [20.0], [-5.0]]
    )  # ranked by q, bootstrapped from values (SAC's soft values)
    assert softmax_bootstrap(q, values, math.inf).item() == -5.0
    assert softmax_bootstrap(q * 1e4, q, 1.0).item() == pytest.approx(3.0)  # no overflow at large beta * q


@pytest.mark.parametrize("algo", names("agents"))
def test_softmax_at_infinite_beta_is_bon(algo: str) -> None:
    """With every installed algorithm (third parties' too, so only the agent contract is used): an update of
    the agent built with softmax at beta=inf is the update of the same agent built with bon, to the bit (the
    same candidates, drawn from the same seed, and the same chosen one)."""
    soft = build_agent(f"{algo}+softmax:n=7,beta=inf", 4, 2, 0)
    bon = build_agent(f"{algo}+bon:n=7", 4, 2, 0)  # bon's default: the fp32 argmax
    for i in range(3):
        batch = random_batch(4, 2, 8, torch.Generator().manual_seed(i))
        assert soft.update(batch) == bon.update(batch)


# --- ddpg -----------------------------------------------------------------------------------------------


@torch.no_grad()
def test_ddpg_target_is_one_critic_at_the_target_actors_action() -> None:
    agent = build_agent("ddpg:hidden=8x8", 4, 2, 0)
    for i in range(3):  # move the targets away from the online networks' initial copies
        with torch.enable_grad():
            agent.update(random_batch(4, 2, 16, torch.Generator().manual_seed(10 + i)))
    s = random_batch(4, 2, 16, torch.Generator().manual_seed(1)).next_obs
    a = torch.tanh(agent.actor_target(s))
    direct = agent.critic_target(torch.cat([s, a], dim=-1))[:, 0]
    batch = random_batch(4, 2, 16, torch.Generator().manual_seed(1))
    assert torch.allclose(agent.operator.next_value(agent, batch), direct, atol=1e-6)


@torch.no_grad()
def test_ddpg_candidates_keep_the_target_action_first() -> None:
    agent = build_agent("ddpg:hidden=8x8", 4, 2, 0)
    s = torch.randn(5, 4, generator=torch.Generator().manual_seed(2))
    actions, logp = agent.target_actions(s, 6)
    assert actions.shape == (6, 5, 2) and logp is None
    assert torch.equal(actions[0], torch.tanh(agent.actor_target(s)))
    assert not torch.equal(actions[1], actions[0]) and bool((actions.abs() <= 1).all())
