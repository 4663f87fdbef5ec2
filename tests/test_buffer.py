"""The replay buffer: separate terminated/truncated, ring order, exact state round trip."""

import numpy as np
import pytest
import torch

from viac_bench.learning.buffer import ReplayBuffer


def _fill(buf: ReplayBuffer, n: int, start: int = 0) -> None:
    for i in range(start, start + n):
        buf.add(np.full(3, i), np.full(2, i / 100), float(i), np.full(3, i + 0.5), i % 7 == 6, i % 5 == 4)


def test_fields_are_stored_apart():
    buf = ReplayBuffer(3, 2, 100)
    _fill(buf, 10)
    b = buf.batch(torch.arange(10))
    assert b.obs.shape == (10, 3) and b.action.shape == (10, 2) and b.reward.shape == (10,)
    assert torch.equal(b.obs[:, 0], torch.arange(10.0))
    assert torch.equal(b.next_obs[:, 0], torch.arange(10.0) + 0.5)
    assert torch.allclose(b.action[:, 1], torch.arange(10.0) / 100)
    assert torch.equal(b.terminated, torch.tensor([float(i % 7 == 6) for i in range(10)]))
    assert torch.equal(b.truncated, torch.tensor([float(i % 5 == 4) for i in range(10)]))
    episodes, steps = buf.episode_index(np.arange(10))
    # episodes end at i=4 (truncated), 6 (terminated), 9 (truncated)
    assert episodes.tolist() == [0, 0, 0, 0, 0, 1, 1, 2, 2, 2]
    assert steps.tolist() == [0, 1, 2, 3, 4, 0, 1, 0, 1, 2]


def test_ring_overwrites_oldest_and_samples_only_filled_rows():
    buf = ReplayBuffer(3, 2, 8)
    _fill(buf, 5)
    assert len(buf) == 5
    assert buf.sample(1000).reward.max() <= 4
    _fill(buf, 6, start=5)
    assert len(buf) == 8 and buf.ptr == 3
    assert sorted(buf.batch(torch.arange(8)).reward.tolist()) == [float(i) for i in range(3, 11)]


def test_state_dict_round_trip_draws_the_same_batches():
    a = ReplayBuffer(3, 2, 50, seed=3)
    _fill(a, 70)
    a.sample(16)
    state = a.state_dict()
    b = ReplayBuffer(3, 2, 50, seed=99)
    b.load_state_dict(state)
    for _ in range(3):
        x, y = a.sample(32), b.sample(32)
        assert torch.equal(x.obs, y.obs) and torch.equal(x.terminated, y.terminated)
    _fill(a, 3, start=70)
    _fill(b, 3, start=70)
    assert torch.equal(a.batch(torch.arange(50)).reward, b.batch(torch.arange(50)).reward)
    with pytest.raises(ValueError, match="shape"):
        ReplayBuffer(3, 2, 51).load_state_dict(state)


def test_goals_are_optional():
    buf = ReplayBuffer(3, 1, 10, goal_dim=2)
    buf.add(
        np.zeros(3), np.zeros(1), 0.0, np.zeros(3), False, False, np.array([1.0, 2.0]), np.array([3.0, 4.0])
    )
    achieved, desired = buf.goals(torch.tensor([0]))
    assert achieved.tolist() == [[1.0, 2.0]] and desired.tolist() == [[3.0, 4.0]]
    with pytest.raises(ValueError):
        buf.add(np.zeros(3), np.zeros(1), 0.0, np.zeros(3), False, False)
