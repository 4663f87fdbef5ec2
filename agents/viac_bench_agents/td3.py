"""TD3 (Fujimoto et al. 2018) with a pluggable value-improvement operator.

Read top to bottom: config, networks, acting, the pieces the operator builds the target from, the update,
and checkpointing. The critic target is the marked `td_target` line in `update`; the operator hook is the
line above it (viac_bench.api.Operator). With the `none` operator this is plain TD3; with `expectile` it
is the paper's VI-TD3.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from viac_bench.api import AgentPlugin, Operator, check_range
from viac_bench.buffer import Batch
from viac_bench.targets import polyak_update, td_target
from viac_bench_agents.config import OffPolicyConfig
from viac_bench_agents.nets import (
    EnsembleMLP,
    TwinCritic,
    adam,
    as_batch,
    batched_mlp,
    clone_tree,
    frozen_copy,
    load_optimizer_state,
    optimizer_state,
)


@dataclass(frozen=True)
class TD3Config(OffPolicyConfig):
    policy_delay: int = 2
    """Critic updates per actor (and target network) update."""
    target_noise: float = 0.2
    """Std of the Gaussian noise on target-policy actions (target policy smoothing)."""
    noise_clip: float = 0.5
    """The target noise is clipped to [-noise_clip, noise_clip]."""
    exploration_noise: float = 0.1
    """Std of the Gaussian noise on acting actions while exploring (actions live in [-1, 1])."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_range("td3", "policy_delay", self.policy_delay, 1)
        check_range("td3", "target_noise", self.target_noise, 0.0)
        check_range("td3", "noise_clip", self.noise_clip, 0.0)
        check_range("td3", "exploration_noise", self.exploration_noise, 0.0)


class TD3:
    """Twin critics, a deterministic tanh actor, delayed actor and target updates, target policy smoothing."""

    def __init__(self, obs_dim: int, act_dim: int, config: TD3Config, operator: Operator, seed: int) -> None:
        self.config, self.operator = config, operator
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.gen = torch.Generator().manual_seed(int(seed))  # every random draw of this agent
        self.actor = EnsembleMLP(1, [obs_dim, *config.hidden, act_dim], self.gen)
        self.critic = TwinCritic(obs_dim, act_dim, config.hidden, self.gen)
        self.actor_target = frozen_copy(self.actor)
        self.critic_target = frozen_copy(self.critic)
        self.actor_opt = adam(self.actor.params(), config.lr)
        self.critic_opt = adam(self.critic.net.params(), config.lr)
        self.updates = 0
        operator.setup(self)

    # --- the policy ------------------------------------------------------------------------------
    @staticmethod
    def _pi(params: list[torch.Tensor], obs: torch.Tensor) -> torch.Tensor:
        """The deterministic policy tanh(MLP(obs)): [*lead, act_dim] for obs [*lead, obs_dim]."""
        return torch.tanh(batched_mlp(params, obs.unsqueeze(0))[0])

    def _noise(self, shape: torch.Size | tuple[int, ...], std: float, clip: float | None) -> torch.Tensor:
        noise = torch.randn(shape, generator=self.gen) * std
        return noise if clip is None else noise.clamp(-clip, clip)

    @torch.no_grad()
    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        a = self._pi(self.actor.params(), as_batch(obs))
        if explore:
            a = (a + self._noise(a.shape, self.config.exploration_noise, None)).clamp(-1.0, 1.0)
        return a.numpy()

    @torch.no_grad()
    def q_value(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        """min(Q1, Q2)(s, a): the value the target bootstraps from."""
        return self.critic(as_batch(obs), as_batch(action)).min(dim=0).values.numpy()

    # --- what the operator builds the target from (viac_bench.api.ValueModel) ---------------------
    def target_actions(
        self, next_obs: torch.Tensor, n: int, policy: list[torch.Tensor] | None = None
    ) -> tuple[torch.Tensor, None]:
        params = self.actor_target.params() if policy is None else policy
        a = self._pi(params, next_obs).expand(n, *next_obs.shape[:-1], self.act_dim)
        return self.renoise(a), None

    def target_q(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.critic_target(obs, action)

    def soft_value(self, q: torch.Tensor, logp: torch.Tensor | None) -> torch.Tensor:
        return q

    def renoise(self, action: torch.Tensor) -> torch.Tensor:
        cfg = self.config
        return (action + self._noise(action.shape, cfg.target_noise, cfg.noise_clip)).clamp(-1.0, 1.0)

    def improvement_params(self) -> list[torch.Tensor]:
        return self.actor_target.params()

    def improvement_optimizer(self) -> torch.optim.Optimizer:
        return self.actor_opt

    def improvement_loss(self, policy: list[torch.Tensor], obs: torch.Tensor) -> torch.Tensor:
        return -self.critic_target.q1(obs, self._pi(policy, obs)).mean()

    # --- learning ----------------------------------------------------------------------------------
    def update(self, batch: Batch) -> dict[str, float]:
        cfg = self.config
        self.updates += 1

        next_value = self.operator.next_value(self, batch).detach()  # operator hook: V(s')
        target = td_target(batch.reward, batch.terminated, cfg.gamma, next_value)  # <- THE critic target
        q = self.critic(batch.obs, batch.action)  # [2, B]
        critic_loss = self.operator.critic_loss(target.unsqueeze(0) - q)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()

        metrics = {
            "critic_loss": critic_loss.item(),
            "target_mean": target.mean().item(),
            "bootstrap_mean": next_value.mean().item(),
            "q_mean": q.detach().mean().item(),
        }
        if self.updates % cfg.policy_delay == 0:
            # Critic weights are read detached: the actor loss builds no gradient for them.
            actor_loss = -self.critic.q1(batch.obs, self._pi(self.actor.params(), batch.obs)).mean()
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.actor_opt.step()
            polyak_update(list(self.critic_target.parameters()), list(self.critic.parameters()), cfg.polyak)
            polyak_update(list(self.actor_target.parameters()), list(self.actor.parameters()), cfg.polyak)
            metrics["actor_loss"] = actor_loss.item()
        return metrics

    # --- checkpointing ---------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "nets": {k: clone_tree(getattr(self, k).state_dict()) for k in _NETS},
            "optimizers": {k: optimizer_state(getattr(self, k)) for k in _OPTS},
            "operator": clone_tree(self.operator.state_dict()),
            "updates": self.updates,
            "rng": self.gen.get_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for k in _NETS:
            getattr(self, k).load_state_dict(state["nets"][k])
        for k in _OPTS:
            load_optimizer_state(getattr(self, k), state["optimizers"][k])
        self.operator.load_state_dict(state["operator"])
        self.updates = int(state["updates"])
        self.gen.set_state(state["rng"])


_NETS = ("actor", "critic", "actor_target", "critic_target")
_OPTS = ("actor_opt", "critic_opt")

PLUGIN = AgentPlugin(
    "td3", TD3Config, TD3, "TD3 (Fujimoto et al. 2018): twin critics, delayed deterministic actor"
)
