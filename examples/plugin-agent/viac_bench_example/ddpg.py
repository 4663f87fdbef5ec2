"""DDPG (Lillicrap et al. 2016) with a pluggable value-improvement operator: a third party's algorithm.

Read top to bottom: config, networks, acting, the pieces an operator builds the critic target from
(`viac_bench.contracts.ValueModel`), the update, and checkpointing. The critic target is the marked
`td_target`
line in `update`; the operator hook is the line above it. With the `none` operator this is plain DDPG.

DDPG is TD3 without TD3's three changes: one critic (no min over twins), the actor and the targets updated at
every critic update (no delay), and no noise on the target action (no target policy smoothing). The other
defaults are the built-in td3's (256-256 ReLU MLPs, Adam 3e-4, batch 256, polyak 0.005, Gaussian
exploration noise 0.1), so `ddpg` against `td3` isolates those three changes, as the TD3 paper's "our DDPG"
ablation does (Fujimoto et al. 2018).

Operators that ask for n > 1 target actions (`bon`, `softmax`) get the target actor's action itself as the
first candidate and n - 1 perturbed copies of it (clipped Gaussian noise, `candidate_noise`): a deterministic
policy has nothing else to sample, and keeping the unperturbed action makes n = 1 exactly DDPG's target.

Only viac-bench's ground floor is imported (api, offpolicy, targets, buffer); the networks are plain
`torch.nn`.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from viac_bench.contracts import AgentPlugin, Batch, Operator, check_range
from viac_bench.learning.hyperparameters import OffPolicyConfig
from viac_bench.learning.targets import frozen_copy, polyak_update, td_target


@dataclass(frozen=True)
class DDPGConfig(OffPolicyConfig):
    """The ground floor's off-policy hyperparameters (lr, hidden, batch_size, gamma, polyak, buffer_size,
    learning_starts, replay_ratio: td3's defaults, checked there) and DDPG's own noise."""

    exploration_noise: float = 0.1
    """Std of the Gaussian noise on acting actions while exploring (actions live in [-1, 1])."""
    candidate_noise: float = 0.2
    """Std of the noise on the n - 1 extra target actions an operator asks for (never on the first)."""
    candidate_clip: float = 0.5
    """That noise is clipped to [-candidate_clip, candidate_clip]."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_range("ddpg", "exploration_noise", self.exploration_noise, 0.0)
        check_range("ddpg", "candidate_noise", self.candidate_noise, 0.0)
        check_range("ddpg", "candidate_clip", self.candidate_clip, 0.0)


# --- networks: plain MLPs, also callable with their parameters passed in (pg's improved copy) ------------


def _mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (fan_in, fan_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        layers += [nn.Linear(fan_in, fan_out)] + ([nn.ReLU()] if i < len(sizes) - 2 else [])
    return nn.Sequential(*layers)


def _forward(params: list[torch.Tensor], x: torch.Tensor) -> torch.Tensor:
    """The MLP of `_mlp` given as its parameters [w0, b0, w1, b1, ...], on x [*lead, in]."""
    for i in range(0, len(params), 2):
        x = F.linear(x, params[i], params[i + 1])
        if i + 2 < len(params):
            x = torch.relu(x)
    return x


class DDPG:
    """One critic, a deterministic tanh actor, actor and target updates at every step, no target smoothing."""

    def __init__(self, obs_dim: int, act_dim: int, config: DDPGConfig, operator: Operator, seed: int) -> None:
        self.config, self.operator = config, operator
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.gen = torch.Generator().manual_seed(int(seed))  # every random draw after construction
        with torch.random.fork_rng(
            devices=[]
        ):  # torch.nn's init draws from the global RNG: seed it, restore it
            torch.manual_seed(int(seed))
            self.actor = _mlp([obs_dim, *config.hidden, act_dim])
            self.critic = _mlp([obs_dim + act_dim, *config.hidden, 1])
        self.actor_target, self.critic_target = frozen_copy(self.actor), frozen_copy(self.critic)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=config.lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=config.lr)
        self.updates = 0
        operator.setup(self)

    @staticmethod
    def _pi(params: list[torch.Tensor], obs: torch.Tensor) -> torch.Tensor:
        """The deterministic policy tanh(MLP(obs)): [*lead, act_dim]."""
        return torch.tanh(_forward(params, obs))

    @staticmethod
    def _q(params: list[torch.Tensor], obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Q(s, a) [*lead]; obs and actions broadcast (obs [1, B, o] meets n candidates [n, B, a])."""
        lead = torch.broadcast_shapes(obs.shape[:-1], action.shape[:-1])
        x = torch.cat([obs.expand(*lead, obs.shape[-1]), action.expand(*lead, action.shape[-1])], dim=-1)
        return _forward(params, x).squeeze(-1)

    def _noise(self, shape: tuple[int, ...], std: float, clip: float | None) -> torch.Tensor:
        noise = torch.randn(shape, generator=self.gen) * std
        return noise if clip is None else noise.clamp(-clip, clip)

    # --- acting ------------------------------------------------------------------------------------
    @torch.no_grad()
    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        a = self._pi(list(self.actor.parameters()), torch.as_tensor(obs, dtype=torch.float32))
        if explore:
            a = (a + self._noise(tuple(a.shape), self.config.exploration_noise, None)).clamp(-1.0, 1.0)
        return a.numpy()

    @torch.no_grad()
    def q_value(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        o, a = (torch.as_tensor(x, dtype=torch.float32) for x in (obs, action))
        return self._q(list(self.critic.parameters()), o, a).numpy()

    # --- what an operator builds the target from (viac_bench.contracts.ValueModel) -----------------------
    def target_actions(
        self, next_obs: torch.Tensor, n: int, policy: list[torch.Tensor] | None = None
    ) -> tuple[torch.Tensor, None]:
        params: list[torch.Tensor] = list(self.actor_target.parameters()) if policy is None else policy
        a = self._pi(params, next_obs).unsqueeze(0)  # [1, B, A]: DDPG's own target action
        if n == 1:
            return a, None
        cfg = self.config
        noise = self._noise((n - 1, *a.shape[1:]), cfg.candidate_noise, cfg.candidate_clip)
        return torch.cat([a, (a + noise).clamp(-1.0, 1.0)]), None

    def target_q(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """[1, *lead]: one target critic, on the critics' axis the twin-critic agents use for two."""
        return self._q(list(self.critic_target.parameters()), obs, action).unsqueeze(0)

    def soft_value(self, q: torch.Tensor, logp: torch.Tensor | None) -> torch.Tensor:
        return q

    def renoise(self, action: torch.Tensor) -> torch.Tensor:
        return action  # no target policy smoothing in DDPG

    def improvement_params(self) -> list[torch.Tensor]:
        return list(self.actor_target.parameters())

    def improvement_optimizer(self) -> torch.optim.Optimizer:
        return self.actor_opt

    def improvement_loss(self, policy: list[torch.Tensor], obs: torch.Tensor) -> torch.Tensor:
        return -self._q(list(self.critic_target.parameters()), obs, self._pi(policy, obs)).mean()

    # --- learning ----------------------------------------------------------------------------------
    def update(self, batch: Batch) -> dict[str, float]:
        cfg = self.config
        self.updates += 1

        next_value = self.operator.next_value(self, batch).detach()  # operator hook: V(s')
        target = td_target(batch.reward, batch.terminated, cfg.gamma, next_value)  # <- THE critic target
        q = self._q(list(self.critic.parameters()), batch.obs, batch.action).unsqueeze(0)  # [1, B]
        critic_loss = self.operator.critic_loss(target.unsqueeze(0) - q)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()

        # The critic is read through detached weights: the actor loss builds no gradient for it.
        critic = [p.detach() for p in self.critic.parameters()]
        actor_loss = -self._q(critic, batch.obs, self._pi(list(self.actor.parameters()), batch.obs)).mean()
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()
        polyak_update(list(self.critic_target.parameters()), list(self.critic.parameters()), cfg.polyak)
        polyak_update(list(self.actor_target.parameters()), list(self.actor.parameters()), cfg.polyak)
        return {
            "critic_loss": critic_loss.item(),
            "target_mean": target.mean().item(),
            "bootstrap_mean": next_value.mean().item(),
            "q_mean": q.detach().mean().item(),
            "actor_loss": actor_loss.item(),
        }

    # --- checkpointing (tensors and plain values only: torch.load(weights_only=True)) ----------------
    def state_dict(self) -> dict[str, Any]:
        return copy.deepcopy(
            {
                "nets": {k: getattr(self, k).state_dict() for k in _NETS},
                "optimizers": {k: getattr(self, k).state_dict() for k in _OPTS},
                "operator": self.operator.state_dict(),
                "updates": self.updates,
                "rng": self.gen.get_state(),
            }
        )

    def load_state_dict(self, state: dict[str, Any]) -> None:
        state = copy.deepcopy(state)  # optimizers keep the tensors they are given: never share a caller's
        for k in _NETS:
            getattr(self, k).load_state_dict(state["nets"][k])
        for k in _OPTS:
            getattr(self, k).load_state_dict(state["optimizers"][k])
        self.operator.load_state_dict(state["operator"])
        self.updates = int(state["updates"])
        self.gen.set_state(state["rng"])


_NETS = ("actor", "critic", "actor_target", "critic_target")
_OPTS = ("actor_opt", "critic_opt")

PLUGIN = AgentPlugin(
    "ddpg", DDPGConfig, DDPG, "DDPG (Lillicrap et al. 2016): one critic, deterministic actor (example plugin)"
)
