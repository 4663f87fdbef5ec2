"""The shared critic-target math, on small hand-checkable tensors."""

import torch

from viac_bench.learning.targets import expectile_loss, polyak_update, td_target


def test_td_target_bootstraps_unless_terminated():
    reward = torch.tensor([1.0, 1.0, -2.0])
    terminated = torch.tensor([0.0, 1.0, 0.0])
    next_value = torch.tensor([10.0, 10.0, 4.0])
    out = td_target(reward, terminated, 0.5, next_value)
    assert torch.equal(out, torch.tensor([6.0, 1.0, 0.0]))


def test_expectile_weights_follow_the_sign_of_the_td_error():
    err = torch.tensor([2.0, -2.0])
    # tau where target > prediction (positive error), 1 - tau where below
    assert torch.isclose(expectile_loss(err[:1], 0.75), torch.tensor(0.75 * 4.0))
    assert torch.isclose(expectile_loss(err[1:], 0.75), torch.tensor(0.25 * 4.0))
    assert torch.isclose(expectile_loss(err, 0.75), torch.tensor((3.0 + 1.0) / 2))
    assert expectile_loss(torch.zeros(3), 0.9) == 0


def test_expectile_half_is_half_the_mse():
    err = torch.tensor([0.5, -1.5, 3.0, -0.25])
    assert torch.isclose(expectile_loss(err, 0.5), 0.5 * err.square().mean())


def test_polyak_update_in_place():
    target = [torch.zeros(2), torch.ones(3)]
    source = [torch.ones(2), torch.full((3,), 3.0)]
    polyak_update(target, source, 0.25)
    assert torch.allclose(target[0], torch.full((2,), 0.25))
    assert torch.allclose(target[1], torch.full((3,), 1.5))
    assert torch.equal(source[0], torch.ones(2))


def test_expectile_operator_at_half_is_half_the_operator_mse():
    from viac_bench.core import registry

    err = torch.tensor([[0.5, -1.5, 3.0], [1.0, 2.0, -0.5]])  # two critics
    exp = registry.operators.get("expectile")
    none = registry.operators.get("none")
    half = exp.build(exp.config(tau=0.5)).critic_loss(err)
    assert torch.isclose(half, 0.5 * none.build(none.config()).critic_loss(err))
    assert torch.isclose(none.build(none.config()).critic_loss(err), err.square().mean(dim=1).sum())
