"""What off-policy actor-critic plugins share beyond the contracts of `viac_bench.api`.

Ground floor for plugins: `OffPolicyConfig`, the hyperparameters every such algorithm has, with their range
checks (an algorithm's config extends it), `critic_target`, the operator hook and the one marked TD target
every agent's critic step goes through, and `StatelessOperator`, the base of value-improvement operators
that keep no state between updates and keep the algorithm's own critic loss (`own_critic_loss`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import torch

from viac_bench.api import Operator, UsageError, ValueModel, check_range
from viac_bench.targets import mse_loss, td_target

if TYPE_CHECKING:
    from viac_bench.buffer import Batch


@dataclass(frozen=True)
class OffPolicyConfig:
    """An off-policy actor-critic's shared hyperparameters (the defaults are TD3's, Fujimoto et al. 2018,
    as the VIAC paper runs it). Errors name the algorithm: the config class's name without `Config`."""

    lr: float = 3e-4
    """Adam learning rate of the actor and the critics."""
    hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of every MLP (ReLU); written `256x256` in a spec."""
    batch_size: int = 256
    """Transitions per gradient update."""
    gamma: float = 0.99
    """Discount factor."""
    polyak: float = 0.005
    """Target networks move this fraction of the way to the online ones after each (actor) update."""
    buffer_size: int = 1_000_000
    """Replay capacity in transitions (the loop allocates at most the run's env steps)."""
    learning_starts: int = 10_000
    """Env steps of uniform random actions before the first update (the paper's 1e4; their code 5e3)."""
    replay_ratio: float = 1.0
    """Gradient updates per env step; fractional or > 1 (the paper's compute-matched baseline, Fig. 7)."""

    @property
    def owner(self) -> str:
        """The algorithm's name in error messages: `TD3Config` -> `td3`."""
        return type(self).__name__.removesuffix("Config").lower()

    def __post_init__(self) -> None:
        owner = self.owner
        check_range(owner, "lr", self.lr, 0.0, low_open=True)
        check_range(owner, "batch_size", self.batch_size, 1)
        check_range(owner, "gamma", self.gamma, 0.0, 1.0, high_open=True)
        check_range(owner, "polyak", self.polyak, 0.0, 1.0, low_open=True)
        check_range(owner, "buffer_size", self.buffer_size, 1)
        check_range(owner, "learning_starts", self.learning_starts, 0)
        check_range(owner, "replay_ratio", self.replay_ratio, 0.0, low_open=True)
        if not self.hidden or min(self.hidden) < 1:
            raise UsageError(f"{owner}: hidden={self.hidden!r} needs at least one layer, each width >= 1")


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
    """The base of an operator that keeps nothing between updates (`viac_bench.api.Operator`): `setup` picks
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
