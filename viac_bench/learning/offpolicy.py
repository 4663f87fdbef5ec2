"""What off-policy actor-critic plugins share beyond the contracts of `viac_bench.contracts`.

Ground floor for plugins (beside `viac_bench.learning.hyperparameters.OffPolicyConfig`, the hyperparameters
every such algorithm has): `critic_target`, the operator hook and the one marked TD target every agent's
critic step goes through, and `StatelessOperator`, the base of value-improvement operators
that keep no state between updates and keep the algorithm's own critic loss (`own_critic_loss`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import torch

from viac_bench.contracts import Operator, ValueModel
from viac_bench.learning.targets import mse_loss, td_target

if TYPE_CHECKING:
    from viac_bench.contracts import Batch


def critic_target(
    model: ValueModel,
    operator: Operator,
    batch: Batch,
    gamma: float,
    clip: Callable[[torch.Tensor], torch.Tensor] = lambda value: value,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The critic target of every agent and the bootstrap V(s') it came from, ``(target, next_value)``: the
    operator's next-state value (no gradient), passed through `clip` where the agent bounds it (TD7's value
    clipping), then the one-step TD target. The operator is where a value-improved variant differs."""
    next_value = clip(operator.next_value(model, batch).detach())  # operator hook: V(s')
    target = td_target(batch.reward, batch.terminated, gamma, next_value)  # <- THE critic target
    return target, next_value


def own_critic_loss(model: ValueModel) -> Callable[[torch.Tensor], torch.Tensor]:
    """The algorithm's own critic loss, which operators that change only the target keep: the agent's
    `own_critic_loss` where it has one (TD7: LAP's Huber loss), else `mse_loss` (TD3, SAC, DDPG)."""
    return getattr(model, "own_critic_loss", mse_loss)


class StatelessOperator:
    """The base of an operator that keeps nothing between updates (`viac_bench.contracts.Operator`): `setup`
    picks
    the algorithm's own critic loss, which `critic_loss` applies; nothing to save or load. A subclass
    defines `next_value` (and `critic_loss` where it replaces the loss)."""

    _loss: Callable[[torch.Tensor], torch.Tensor] = staticmethod(mse_loss)

    def setup(self, model: ValueModel) -> None:
        self._loss = own_critic_loss(model)

    def critic_loss(self, td_error: torch.Tensor) -> torch.Tensor:
        return self._loss(td_error)

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        pass
