"""What TD3 and SAC (and TD7) share around their networks: the update's precision, Adam, and the checkpoint
of networks and optimizers."""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Sequence
from typing import Any

import torch


def autocast(
    precision: str, device: torch.device | str = "cpu"
) -> torch.autocast | contextlib.nullcontext[None]:
    """The forward-pass context of an update in `precision` (LearnerConfig.precision): bf16 autocast, or
    nothing for fp32 (no disabled torch.autocast to enter and leave)."""
    if precision != "bf16":
        return contextlib.nullcontext()
    return torch.autocast(torch.device(device).type, dtype=torch.bfloat16)


def adam(params: Sequence[torch.Tensor], lr: float) -> torch.optim.Adam:
    """Fused Adam (one kernel for all parameters; available on CPU since torch 2.4)."""
    return torch.optim.Adam(list(params), lr=lr, fused=True)


def optimizer_state(opt: torch.optim.Optimizer) -> dict[str, Any]:
    """A deep copy of an optimizer's state dict (its tensors keep changing in place after this call)."""
    return copy.deepcopy(opt.state_dict())


def load_optimizer_state(opt: torch.optim.Optimizer, state: dict[str, Any]) -> None:
    # load_state_dict keeps tensors it does not need to cast: copy, so loading twice from one dict is safe.
    opt.load_state_dict(copy.deepcopy(state))


def learner_state(owner: Any, nets: Sequence[str], opts: Sequence[str]) -> dict[str, Any]:
    """The checkpoint of an agent's networks, optimizers, operator and update count, by attribute name (a
    snapshot: every tensor cloned). `load_learner_state` restores it."""
    return {
        "nets": {k: clone_tree(getattr(owner, k).state_dict()) for k in nets},
        "optimizers": {k: optimizer_state(getattr(owner, k)) for k in opts},
        "operator": clone_tree(owner.operator.state_dict()),
        "updates": owner.updates,
    }


def load_learner_state(owner: Any, nets: Sequence[str], opts: Sequence[str], state: dict[str, Any]) -> None:
    for k in nets:
        getattr(owner, k).load_state_dict(state["nets"][k])
    for k in opts:
        load_optimizer_state(getattr(owner, k), state["optimizers"][k])
    owner.operator.load_state_dict(state["operator"])
    owner.updates = int(state["updates"])


def clone_tree(tree: Any) -> Any:
    """Tensors cloned (detached) inside nested dicts and lists: a snapshot of live state."""
    if isinstance(tree, torch.Tensor):
        return tree.detach().clone()
    if isinstance(tree, dict):
        return {k: clone_tree(v) for k, v in tree.items()}
    if isinstance(tree, list | tuple):
        return type(tree)(clone_tree(v) for v in tree)
    return tree
