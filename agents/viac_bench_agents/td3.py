"""TD3 (Fujimoto et al. 2018) with a pluggable value-improvement operator.

Read top to bottom: config, networks, acting, the pieces the operator builds the target from, the update,
and checkpointing. The critic target is the marked `td_target` line in `update`; the operator hook is the
line above it (viac_bench.api.Operator). With the `none` operator this is plain TD3; with `expectile` it
is the paper's VI-TD3.

Shapes carry a leading seed axis S (seeds.SeedAxis): S = 1 for an ordinary run, S > 1 when several seeds
train in one process; every mean over the batch is per seed and losses sum over seeds, so seed s moves
exactly as its own unbatched run would.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from viac_bench.api import AgentPlugin, Operator, check_range
from viac_bench.buffer import Batch
from viac_bench.targets import frozen_copy, polyak_update, td_target
from viac_bench_agents.config import OffPolicyConfig
from viac_bench_agents.kernels import adam_step, clear_grads
from viac_bench_agents.nets import EnsembleMLP, TwinCritic, batched_mlp
from viac_bench_agents.seeds import SeedAxis, mean_per_seed
from viac_bench_agents.training import adam, autocast, learner_state, load_learner_state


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

    supports_seed_axis = True
    supports_device = True

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        config: TD3Config,
        operator: Operator,
        seed: int | list[int],
        device: str = "cpu",
    ) -> None:
        self.config, self.operator = config, operator
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.device = torch.device(device)
        self.seed_axis = SeedAxis(seed, self.device)  # generators per seed: every random draw of this agent
        gens, n_seeds = self.seed_axis.init_gens, self.seed_axis.size
        self.actor = EnsembleMLP(n_seeds, [obs_dim, *config.hidden, act_dim], gens).to(self.device)
        self.critic = TwinCritic(obs_dim, act_dim, config.hidden, gens).to(self.device)
        self.actor_target = frozen_copy(self.actor)
        self.critic_target = frozen_copy(self.critic)
        self.actor_opt = adam(self.actor.params(), config.lr)
        self.critic_opt = adam(self.critic.net.params(), config.lr)
        self.updates = 0
        operator.setup(self)

    # --- the policy ------------------------------------------------------------------------------
    @staticmethod
    def _pi(params: list[torch.Tensor], obs: torch.Tensor) -> torch.Tensor:
        """The deterministic policy tanh(MLP(obs)): [S, *lead, act_dim] for obs [S, *lead, obs_dim]."""
        return torch.tanh(batched_mlp(params, obs))

    def _noise(self, shape: torch.Size | tuple[int, ...], std: float, clip: float | None) -> torch.Tensor:
        noise = self.seed_axis.randn(shape) * std
        return noise if clip is None else noise.clamp(-clip, clip)

    @torch.no_grad()
    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        x = self.seed_axis.tensor(obs)
        a = self._pi(self.actor.params(), self.seed_axis.lead(x))
        if explore:  # in place on the fresh tanh output: the same numbers, two allocations fewer per step
            a = a.add_(self.seed_axis.randn(a.shape).mul_(self.config.exploration_noise)).clamp_(-1.0, 1.0)
        return self.seed_axis.numpy(a.reshape(*x.shape[:-1], self.act_dim))

    @torch.no_grad()
    def q_value(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        """min(Q1, Q2)(s, a): the value the target bootstraps from."""
        o, a, lead = self.seed_axis.tensor(obs), self.seed_axis.tensor(action), self.seed_axis.lead
        return self.seed_axis.numpy(self.critic(lead(o), lead(a)).min(dim=0).values.reshape(o.shape[:-1]))

    # --- what the operator builds the target from (viac_bench.api.ValueModel) ---------------------
    def target_actions(
        self, next_obs: torch.Tensor, n: int, policy: list[torch.Tensor] | None = None
    ) -> tuple[torch.Tensor, None]:
        params = self.actor_target.params() if policy is None else policy
        a = self._pi(params, next_obs).unsqueeze(-3)  # [S, 1, B, A]
        return self.renoise(a.expand(*a.shape[:-3], n, *a.shape[-2:])), None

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
        return -mean_per_seed(self.critic_target.q1(obs, self._pi(policy, obs))).sum()

    # --- learning ----------------------------------------------------------------------------------
    def update(self, batch: Batch) -> dict[str, Any]:
        """One update; metrics are floats (S = 1) or lists of one float per seed."""
        cfg = self.config
        self.updates += 1
        batch = self.seed_axis.batch(batch.to(self.device))  # [S, B, ...]

        with autocast(cfg.precision, self.device):  # forward passes only (fp32: a no-op)
            next_value = self.operator.next_value(self, batch).detach()  # operator hook: V(s')
            target = td_target(batch.reward, batch.terminated, cfg.gamma, next_value)  # <- THE critic target
            q = self.critic(batch.obs, batch.action)  # [2, S, B]
            critic_loss = self.operator.critic_loss(target.unsqueeze(0) - q)  # summed over critics, seeds
        clear_grads(self.critic_opt)
        critic_loss.backward()
        adam_step(self.critic_opt)

        metrics = {
            "critic_loss": self.seed_axis.loss_per_seed(self.operator.critic_loss, critic_loss, q, target),
            "target_mean": mean_per_seed(target),
            "bootstrap_mean": mean_per_seed(next_value),
            "q_mean": mean_per_seed(q.detach().transpose(0, 1)),
        }
        if self.updates % cfg.policy_delay == 0:
            # Critic weights are read detached: the actor loss builds no gradient for them.
            with autocast(cfg.precision, self.device):
                q_pi = self.critic.q1(batch.obs, self._pi(self.actor.params(), batch.obs))  # [S, B]
                actor_loss = -q_pi.mean(dim=-1)
            clear_grads(self.actor_opt)
            actor_loss.sum().backward()
            adam_step(self.actor_opt)
            polyak_update(self.critic_target.net.params(), self.critic.net.params(), cfg.polyak)
            polyak_update(self.actor_target.params(), self.actor.params(), cfg.polyak)
            metrics["actor_loss"] = actor_loss
        return self.seed_axis.metrics(metrics)

    # --- checkpointing ---------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {**learner_state(self, _NETS, _OPTS), "rng": self.seed_axis.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        load_learner_state(self, _NETS, _OPTS, state)
        self.seed_axis.load_state_dict(state["rng"])


_NETS = ("actor", "critic", "actor_target", "critic_target")
_OPTS = ("actor_opt", "critic_opt")

PLUGIN = AgentPlugin(
    "td3", TD3Config, TD3, "TD3 (Fujimoto et al. 2018): twin critics, delayed deterministic actor"
)
