"""The prioritized replay buffer (viac_bench.learning.prioritized): probabilities, priority updates, LAP's
pairing with
its Huber loss, and an exact checkpoint round trip."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch

from viac_bench.learning.buffer import ReplayBuffer
from viac_bench.learning.her import HerSpec, HindsightSampler
from viac_bench.learning.prioritized import IndexedBatch, PrioritizedReplayBuffer


def _filled(n: int, capacity: int | None = None, seed: int = 0) -> PrioritizedReplayBuffer:
    buf = PrioritizedReplayBuffer(2, 1, capacity or n, seed=seed)
    for i in range(n):
        buf.add(
            np.full(2, i, np.float32),
            np.zeros(1, np.float32),
            float(i),
            np.zeros(2, np.float32),
            False,
            False,
        )
    return buf


def test_new_rows_start_at_the_max_priority_and_updates_raise_it():
    buf = _filled(3)
    assert buf.priority[:3].tolist() == [1.0, 1.0, 1.0] and buf.max_priority == 1.0
    buf.update_priority(torch.tensor([0, 2]), torch.tensor([0.5, 4.0]))
    assert buf.priority[:3].tolist() == [0.5, 1.0, 4.0] and buf.max_priority == 4.0
    buf.add(np.zeros(2, np.float32), np.zeros(1, np.float32), 0.0, np.zeros(2, np.float32), False, False)
    assert buf.priority[0].item() == 4.0  # the ring overwrote row 0: a new row, at the max priority
    buf.update_priority(torch.tensor([0, 2]), torch.tensor([2.0, 3.0]))
    assert buf.max_priority == 4.0  # only ever raised by updates ...
    buf.reset_max_priority()
    assert buf.max_priority == 3.0  # ... and reset to the largest stored one


def test_rows_are_drawn_in_proportion_to_their_priorities():
    buf = _filled(4)
    buf.update_priority(torch.arange(4), torch.tensor([1.0, 2.0, 0.0, 5.0]))
    assert buf.probabilities().tolist() == [1 / 8, 2 / 8, 0.0, 5 / 8]
    draws = torch.cat([buf.sample_indices(1000) for _ in range(80)])
    freq = torch.bincount(draws, minlength=4).double() / draws.numel()
    assert freq[2] == 0.0  # a zero priority is never drawn
    # 80k draws: the standard error of each share is below 0.002
    assert torch.allclose(freq, torch.tensor([1 / 8, 2 / 8, 0.0, 5 / 8], dtype=torch.float64), atol=0.01)


def test_batches_carry_their_rows_and_the_rows_contents():
    buf = _filled(5)
    batch = buf.sample(16)
    assert isinstance(batch, IndexedBatch) and batch.index.dtype == torch.int64
    assert torch.equal(batch.reward, batch.index.float())  # row i stored reward i
    assert torch.equal(batch.obs[:, 0], batch.index.float())
    assert isinstance(batch.to("cpu"), IndexedBatch)


def test_a_buffer_without_positive_priorities_says_so():
    buf = _filled(2)
    buf.update_priority(torch.arange(2), torch.zeros(2))
    with pytest.raises(ValueError, match="every stored priority is 0"):
        buf.sample(4)
    with pytest.raises(ValueError, match="finite and >= 0"):
        buf.update_priority(torch.arange(2), torch.tensor([1.0, float("nan")]))
    with pytest.raises(ValueError, match="2 priorities for 3 rows"):
        buf.update_priority(torch.arange(3), torch.ones(2))


def test_lap_prioritized_huber_has_uniform_mses_expected_gradient():
    """LAP's result (Fujimoto et al. 2020) that TD7 relies on: with alpha = 1 and every |delta| >= the
    threshold, sampling by priority |delta| and taking the Huber loss's gradient sign(delta) gives, in
    expectation, the uniform MSE gradient delta scaled by N / sum |delta|."""
    from viac_bench_agents.td7 import lap_huber, lap_priority

    delta = torch.tensor([[1.5, -2.0, 3.0, -4.5, 1.0]])
    priority = lap_priority(delta, min_priority=1.0, alpha=1.0)
    assert priority.tolist() == [1.5, 2.0, 3.0, 4.5, 1.0]
    p = priority / priority.sum()
    d = delta.clone().requires_grad_()
    per_row = torch.autograd.grad(lap_huber(d, 1.0) * d.shape[-1], d)[0][0]  # each row's own: sign(delta)
    assert per_row.tolist() == [1.0, -1.0, 1.0, -1.0, 1.0]
    prioritized = (p * per_row).sum()
    uniform_mse = delta[0].mean()  # the mean over rows of d(0.5 delta^2)/d delta = delta
    assert prioritized.item() == pytest.approx(uniform_mse.item() * 5 / priority.sum().item())


def test_state_dict_resumes_sampling_and_priorities_exactly():
    buf = _filled(50, capacity=64, seed=3)
    buf.update_priority(torch.arange(50), torch.linspace(0.5, 3.0, 50))
    buf.sample(8)
    saved = io.BytesIO()
    torch.save(buf.state_dict(), saved)
    saved.seek(0)
    twin = PrioritizedReplayBuffer(2, 1, 64, seed=99)
    twin.load_state_dict(torch.load(saved, weights_only=True))
    for _ in range(5):
        a, b = buf.sample(32), twin.sample(32)
        assert torch.equal(a.index, b.index) and torch.equal(a.obs, b.obs)
        p = torch.rand(32, generator=torch.Generator().manual_seed(int(a.index.sum())))
        buf.update_priority(a.index, p)
        twin.update_priority(b.index, p)
    assert torch.equal(buf.priority, twin.priority) and buf.max_priority == twin.max_priority
    uniform = ReplayBuffer(2, 1, 64)
    with pytest.raises(ValueError, match="saved by a uniform ReplayBuffer"):
        twin.load_state_dict(uniform.state_dict())


def test_hindsight_relabeling_samples_by_priority():
    buf = PrioritizedReplayBuffer(3, 1, 20, seed=0, goal_dim=1)
    for i in range(20):
        g = np.array([float(i)], np.float32)
        obs = np.array([0.0, 0.0, 0.0], np.float32)
        buf.add(obs, np.zeros(1, np.float32), 0.0, obs, False, i == 19, achieved_goal=g, desired_goal=g)
    buf.update_priority(torch.arange(20), torch.tensor([0.0] * 19 + [1.0]))
    sampler = HindsightSampler(HerSpec("future", 1), buf, slice(2, 3), lambda ag, g, info: np.zeros(len(ag)))
    batch = sampler.sample(8)
    assert isinstance(batch, IndexedBatch) and batch.index.tolist() == [19] * 8
