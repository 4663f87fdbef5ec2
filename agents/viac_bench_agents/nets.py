"""Ensembles of MLPs as batched matmuls, and the pieces TD3 and SAC share (Adam, clones, state).

An `EnsembleMLP` holds E independent MLPs as weights [E, in, out] and evaluates all of them with one
`torch.baddbmm` per layer: the twin critics are one E=2 ensemble (one matmul per layer for both), an actor
is E=1. A leading seed axis (the speed issue: S seeds in one process) becomes E = S * 2 critics and E = S
actors without changing the agents. Every network can also run with parameters passed in (`forward_with`):
`pg` evaluates an improved copy of the actor that way, and the actor loss reads the critics through detached
weights, so it builds no gradient for critic weights.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from typing import Any

import torch
from torch import nn


class EnsembleMLP(nn.Module):
    """E MLPs `in -> hidden... -> out`, ReLU between layers: input [E or 1, *lead, in] -> [E, *lead, out]."""

    def __init__(self, members: int, sizes: Sequence[int], generator: torch.Generator) -> None:
        super().__init__()
        self.members, self.sizes = members, tuple(sizes)
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:], strict=True):
            # torch.nn.Linear's default init, U(-1/sqrt(fan_in), 1/sqrt(fan_in)) for weights and biases,
            # as in Fujimoto's TD3 and SB3; drawn from the agent's own generator.
            bound = 1.0 / math.sqrt(fan_in)
            w = torch.empty(members, fan_in, fan_out).uniform_(-bound, bound, generator=generator)
            b = torch.empty(members, 1, fan_out).uniform_(-bound, bound, generator=generator)
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(b))

    def params(self) -> list[torch.Tensor]:
        """Weights and biases interleaved, the order `forward_with` takes."""
        return [p for pair in zip(self.weights, self.biases, strict=True) for p in pair]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.forward_with(self.params(), x)

    def forward_with(self, params: Sequence[torch.Tensor], x: torch.Tensor) -> torch.Tensor:
        return batched_mlp(params, x)


def batched_mlp(params: Sequence[torch.Tensor], x: torch.Tensor) -> torch.Tensor:
    """E MLPs given as [w0, b0, w1, b1, ...] (w [E, in, out], b [E, 1, out]) on x [E or 1, *lead, in]."""
    members = params[0].shape[0]
    lead = x.shape[1:-1]
    h = x.reshape(x.shape[0], -1, x.shape[-1])
    if h.shape[0] != members:
        h = h.expand(members, -1, -1)
    last = len(params) // 2 - 1
    for i in range(last + 1):
        h = torch.baddbmm(params[2 * i + 1], h, params[2 * i])
        if i < last:
            h = torch.relu(h)
    return h.reshape(members, *lead, h.shape[-1])


class TwinCritic(nn.Module):
    """Two Q-networks as one E=2 ensemble: [2, *lead] for obs [*lead, o] and actions [*lead, a]."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int], generator: torch.Generator) -> None:
        super().__init__()
        self.net = EnsembleMLP(2, [obs_dim + act_dim, *hidden, 1], generator)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.forward_with(self.net.params(), obs, action)

    def forward_with(
        self, params: Sequence[torch.Tensor], obs: torch.Tensor, action: torch.Tensor
    ) -> torch.Tensor:
        lead = torch.broadcast_shapes(
            obs.shape[:-1], action.shape[:-1]
        )  # obs [1, B, o] meets actions [n, B, a]
        obs = obs.expand(*lead, obs.shape[-1])
        action = action.expand(*lead, action.shape[-1])
        x = torch.cat([obs, action], dim=-1).unsqueeze(0)
        return self.net.forward_with(params, x).squeeze(-1)

    def q1(self, obs: torch.Tensor, action: torch.Tensor, detach_weights: bool = True) -> torch.Tensor:
        """The first critic alone, [*lead]; with `detach_weights` gradients reach only `obs` and `action`."""
        params = [p[:1].detach() if detach_weights else p[:1] for p in self.net.params()]
        return self.forward_with(params, obs, action)[0]

    def both_detached(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Both critics [2, *lead] through detached weights (for actor losses)."""
        return self.forward_with([p.detach() for p in self.net.params()], obs, action)


def frozen_copy(module: nn.Module) -> nn.Module:
    """A deep copy with gradients off (a target network: moved only by Polyak averaging)."""
    target = copy.deepcopy(module)
    target.requires_grad_(False)
    return target


def adam(params: Sequence[torch.Tensor], lr: float) -> torch.optim.Adam:
    """Fused Adam (one kernel for all parameters; available on CPU since torch 2.4)."""
    return torch.optim.Adam(list(params), lr=lr, fused=True)


def optimizer_state(opt: torch.optim.Optimizer) -> dict[str, Any]:
    """A deep copy of an optimizer's state dict (its tensors keep changing in place after this call)."""
    return copy.deepcopy(opt.state_dict())


def load_optimizer_state(opt: torch.optim.Optimizer, state: dict[str, Any]) -> None:
    # load_state_dict keeps tensors it does not need to cast: copy, so loading twice from one dict is safe.
    opt.load_state_dict(copy.deepcopy(state))


def clone_tree(tree: Any) -> Any:
    """Tensors cloned (detached) inside nested dicts and lists: a snapshot of live state."""
    if isinstance(tree, torch.Tensor):
        return tree.detach().clone()
    if isinstance(tree, dict):
        return {k: clone_tree(v) for k, v in tree.items()}
    if isinstance(tree, list | tuple):
        return type(tree)(clone_tree(v) for v in tree)
    return tree


def as_batch(x: Any) -> torch.Tensor:
    """A float32 tensor from a numpy array or a tensor (no copy where the dtype already fits)."""
    return torch.as_tensor(x, dtype=torch.float32)
