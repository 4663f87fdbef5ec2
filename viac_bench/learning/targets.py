"""The critic-target math every agent shares: one TD target, target networks (a frozen copy moved by one
Polyak update), and the two critic losses (mean squared and expectile).

Ground floor for plugins (imports torch, nothing else of viac-bench). Each function is small on purpose: the
critic target of any agent can be read off one call of `td_target`.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import TypeVar

import torch
from torch import nn


def td_target(
    reward: torch.Tensor, terminated: torch.Tensor, gamma: float, next_value: torch.Tensor
) -> torch.Tensor:
    """The one-step TD target ``reward + gamma * (1 - terminated) * next_value``.

    `terminated` (0/1 floats) means the MDP ended: no value after it. A time-limit truncation is not a
    termination: the state after it still has a value, so `truncated` never enters here (and is never merged
    with `terminated` into a `done`). Shapes broadcast; all three tensors are usually [B].
    """
    return reward + gamma * (1.0 - terminated) * next_value


ModuleT = TypeVar("ModuleT", bound=nn.Module)


def frozen_copy(module: ModuleT) -> ModuleT:
    """A deep copy with gradients off (a target network: moved only by Polyak averaging)."""
    target = copy.deepcopy(module)
    target.requires_grad_(False)
    return target


@torch.no_grad()
def polyak_update(target: Sequence[torch.Tensor], source: Sequence[torch.Tensor], rate: float) -> None:
    """In place, ``target <- (1 - rate) * target + rate * source`` for every pair.

    One `lerp_` per pair: torch's private foreach lerp (one call for the list) measured no faster per update
    (benchmarks/results/kernels_ab.md)."""
    for t, s in zip(target, source, strict=True):
        t.lerp_(s, rate)


def mse_loss(td_error: torch.Tensor) -> torch.Tensor:
    """Sum over critics (and seeds) of the mean squared TD error: the batch is the last axis of `td_error`
    ([.., n_critics, B]), so Fujimoto's TD3 loss mse(Q1) + mse(Q2) is one call."""
    return td_error.square().mean(dim=-1).sum()


def expectile_loss(td_error: torch.Tensor, tau: float) -> torch.Tensor:
    """Mean expectile loss ``|tau - 1[td_error < 0]| * td_error**2`` (td_error = target - prediction).

    The weight is `tau` where the target lies above the prediction and `1 - tau` where below, so tau > 0.5
    fits an upper expectile of the target distribution (the VIAC paper's value-improvement by expectile,
    tau = 0.75). tau = 0.5 gives half the mean squared error.
    """
    weight = torch.where(td_error > 0, tau, 1.0 - tau)
    return (weight * td_error.square()).mean()
