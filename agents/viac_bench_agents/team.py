"""What the team learners share: learning a multi-agent task's team with decentralized actors, on
`viac_bench.envs.multiagent.TeamEnv`'s arrays, and critics that see the team (matd3, masac: centralized
training,
decentralized execution) or each agent alone (itd3, isac: independent learners).

`TeamLearner` goes first among an agent's bases (`class MATD3(TeamLearner, TD3)`): it takes the team,
checks the sizes and the sharing option, and lays the base learner's two networks over the team, each
agent's actor on its own observation row (nets.TeamActor) and twin critics on the joint observation and
joint action (nets.JointCritic). The algorithm's own file then changes only how its policy reads the
actor's rows. Everything else, the operator hook and the critic step included, is the single-agent
algorithm's: the operators see the team as one state and one joint action.

`IndependentLearner` (`class ITD3(IndependentLearner, TD3)`) keeps the actors and gives each agent its own
twin critics on its own observation and action (nets.AgentCritic), trained on the team reward (the
shared-reward setting of cooperative MARL: EPyMARL's common reward, BenchMARL's IDDPG / ISAC on MPE's
shared-reward tasks). Inside its update the batch is laid out agent-leading, [S, n_agents, B, ...]: the
agent axis is one more leading axis to an operator, which reads every axis from the right, so `bon(n)`
ranks n target actions of each agent by that agent's critic and `pg(k)` improves a copy of every agent's
actor against its own critic, under today's operator contract. An agent out of play at s has its TD errors
and policy rows left out of the losses; one that leaves at s' (its row out of play there) bootstraps
nothing.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import torch

from viac_bench.contracts import Batch, Operator, UsageError
from viac_bench.envs.multiagent import Team, split_team_obs, team_act_dim, team_obs_dim
from viac_bench_agents.nets import AgentCritic, JointCritic, TeamActor, TwinCritic, own_action_entries
from viac_bench_agents.seeds import SeedAxis


def masked_mean(x: torch.Tensor, mask: torch.Tensor, dim: int | tuple[int, ...]) -> torch.Tensor:
    """The mean of x over `dim` where mask is 1 (agents in play), 0 where none is."""
    return (x * mask).sum(dim) / mask.sum(dim).clamp(min=1.0)


class TeamLearner:
    """The team's layout of a seed-batched off-policy learner's actor and critics (the module docstring)."""

    team: Team
    share: bool
    config: Any
    device: torch.device

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        config: Any,
        operator: Operator,
        seed: int | list[int],
        device: str = "cpu",
        *,
        team: Team,
    ) -> None:
        name = config.owner
        expected = (team_obs_dim(team), team_act_dim(team))
        if (obs_dim, act_dim) != expected:
            raise ValueError(
                f"{name}: a team of {team.agents} takes obs, act sizes {expected}, got {(obs_dim, act_dim)}"
            )
        self.team = team
        self.share = team.homogeneous if config.share is None else bool(config.share)
        if self.share and not team.homogeneous:
            raise UsageError(
                f"{name}: share=true needs agents of equal observation and action sizes; {team.agents} have "
                f"{team.obs_dims} and {team.act_dims}: use share=false"
            )
        super().__init__(obs_dim, act_dim, config, operator, seed, device)  # type: ignore[call-arg]
        self._own_entries = own_action_entries(team).to(self.device)  # [n_agents, act_dim]

    def _make_actor(self, n_seeds: int, actor_out: int, gens: list[torch.Generator]) -> TeamActor:
        """Each agent's actor; `actor_out` is the team's width, n_agents x the agent's."""
        return TeamActor(self.team, self.share, self.config.hidden, actor_out // self.team.n_agents, gens)

    def _make_critic(self, gens: list[torch.Generator]) -> TwinCritic:
        return JointCritic(self.team, self.config.hidden, gens)


class IndependentLearner(TeamLearner):
    """Each agent's actor and its own twin critics, learning on the team reward (the module docstring)."""

    seed_axis: SeedAxis
    critic: TwinCritic
    _in_play: torch.Tensor
    """[S, n_agents, B]: the agents in play at the states of the update's batch (1.0) and not (0.0)."""

    def _make_critic(self, gens: list[torch.Generator]) -> TwinCritic:
        return AgentCritic(self.team, self.share, self.config.hidden, gens)

    def _agent_rows(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Team observations [S, *lead, team_obs_dim] as agent-leading rows [S, n, *lead, obs_dim] and the
        in-play mask [S, n, *lead]."""
        rows, in_play = split_team_obs(self.team, obs)
        return rows.movedim(-2, 1), (in_play > 0.5).to(rows.dtype).movedim(-1, 1)  # TeamEnv's 0.0 / 1.0

    def _action_rows(self, action: torch.Tensor) -> torch.Tensor:
        """Team actions [S, *lead, n * act_dim] as agent-leading rows [S, n, *lead, act_dim]."""
        team = self.team
        return action.reshape(*action.shape[:-1], team.n_agents, team.act_dim).movedim(-2, 1)

    def _team_layout(self, rows: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        """The actor's output [S, *lead, n, width] for a team observation (acting) as the team's row
        [S, *lead, n * width]; for agent rows (the update) unchanged, [S, n, *lead, width]."""
        return rows.flatten(-2) if obs.shape[-1] == team_obs_dim(self.team) else rows

    def value_batch(self, batch: Batch) -> Batch:
        """The batch agent-leading: obs, next_obs [S, n, B, obs_dim], actions [S, n, B, act_dim], the team
        reward [S, n, B] and each agent's termination [S, n, B] (the team's, or the agent leaving at s').
        Keeps the in-play mask at s for the losses of the update this batch is for."""
        b: Batch = super().value_batch(batch)  # type: ignore[misc]
        obs, self._in_play = self._agent_rows(b.obs)
        next_obs, next_in_play = self._agent_rows(b.next_obs)
        # An agent that leaves at s' ends its own episode there, whatever the rest of the team does.
        terminated = torch.maximum(b.terminated.unsqueeze(1), 1.0 - next_in_play)
        return replace(
            b,
            obs=obs,
            action=self._action_rows(b.action),
            reward=b.reward.unsqueeze(1).expand_as(terminated),  # every agent learns the team reward
            next_obs=next_obs,
            terminated=terminated,
            truncated=b.truncated.unsqueeze(1),
        )

    def _td_in_play(self, td_error: torch.Tensor) -> torch.Tensor:
        return td_error * self._in_play  # [2, S, n, B]: an agent out of play at s contributes no error

    def _batch_mean(self, x: torch.Tensor) -> torch.Tensor:
        return masked_mean(x, self._in_play, dim=-1).sum(-1)  # [S, n, B] -> [S]

    @torch.no_grad()
    def q_value(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        """The mean over the agents in play of min(Q1_i, Q2_i)(o_i, a_i): each estimates the team's return."""
        axis = self.seed_axis
        o, a = axis.tensor(obs), axis.tensor(action)
        rows, in_play = self._agent_rows(axis.lead(o))
        q = self.critic(rows, self._action_rows(axis.lead(a))).min(dim=0).values  # [S, n, M]
        q = masked_mean(q, in_play, dim=1)
        return axis.numpy(q.reshape(o.shape[:-1]))
