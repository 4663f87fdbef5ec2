"""The multi-agent task interface: a PettingZoo parallel env wrapped once, as `viac_bench.envs.TaskEnv`
wraps a single-agent env; and the same env under one centralized controller, the single-agent baseline.

`make_multiagent_env(TaskSpec, seed)` gives a `MultiAgentTaskEnv`, PettingZoo's parallel API as users know it:

- `possible_agents`, the fixed agent list (its order is the agent axis of every array below), and
  `agents`, those still in the episode; `observation_space(agent)` and `action_space(agent)`.
- `reset(seed=None, options=None) -> (observations, infos)` and
  `step(actions) -> (observations, rewards, terminations, truncations, infos)`, dicts keyed by agent. Each
  observation is a fresh flat float32 array; each action lies in [-1, 1] (clipped there, then mapped
  affinely onto the agent's upstream Box); a step takes an action for every agent in `agents` and
  ignores actions of agents that have left. Its dicts hold the agents that acted in it: an agent that
  terminates or is truncated gets its final observation, reward and flag, then leaves `agents`.
  `terminated` and `truncated` are kept apart, per agent.
- the first `reset()` without a seed uses the seed the env was made with; every agent's spaces are seeded
  from it too (each with a stream of its own), so `make_multiagent(seed)` fixes everything the env draws.
- the team reward of a step is the task's declared reduction (`TaskSpec.team_reward`: `sum` or `mean`) of
  the rewards of the agents that acted in it (`team_reward(rewards)`); `episode_return` and
  `agent_returns` ([n_agents], in agent order) sum the team's and each agent's rewards since the reset.

A learner takes the arrays instead (`reset_arrays`, `step_arrays`, both a `TeamStep`): observations
[n_agents, obs_dim], zero-padded where agents' sizes differ, actions [n_agents, act_dim] in the same
layout (an agent reads the first entries of its row), the agents that acted and those still alive as
masks, per-agent rewards and flags, and the team's: `terminated` when the episode ends with every agent
that acted in the last step terminated, `truncated` when it ends otherwise (a time limit: bootstrap).
An agent that has left holds zeros in every slot (observation, reward, flags) and is False in both masks:
its row is padding, never an observation, and a learner must mask it out. `Team` describes the layout
(sizes, the joint observation and joint action a centralized critic sees: every agent's own entries
concatenated in agent order, padding dropped).

`CentralizedParallelEnv` is the centralized controller's view, one gymnasium env that `make_env`
wraps in a `TaskEnv`: observations and actions concatenated in agent order, the team reward, the episode
ending when any agent's does.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any, NamedTuple, TypeVar

import gymnasium as gym
import numpy as np

from viac_bench.envs.spaces import flat_box

if TYPE_CHECKING:
    from viac_bench.contracts import ParallelEnv, TaskSpec, TeamReward

_Array = TypeVar("_Array")  # a numpy array or a torch tensor: anything with reshape and indexing


@dataclass(frozen=True)
class Team:
    """The agents of a multi-agent task as a learner lays them out: one row per agent, in agent order.

    Observations are [..., n_agents, obs_dim] and actions [..., n_agents, act_dim], padded with zeros past
    each agent's own size (`obs_dims`, `act_dims`); the joint observation and joint action of a centralized
    critic are every agent's own entries concatenated in agent order (`joint_obs`, `joint_action`)."""

    agents: tuple[str, ...]
    obs_dims: tuple[int, ...]
    act_dims: tuple[int, ...]
    team_reward: TeamReward

    def __post_init__(self) -> None:
        if not (len(self.agents) == len(self.obs_dims) == len(self.act_dims) >= 1):
            raise ValueError(f"a team needs one obs and one act size per agent, got {self}")
        if len(set(self.agents)) != len(self.agents):
            raise ValueError(f"agent names must be unique, got {self.agents}")

    @property
    def n_agents(self) -> int:
        return len(self.agents)

    @property
    def obs_dim(self) -> int:
        """The padded observation size: the largest agent's."""
        return max(self.obs_dims)

    @property
    def act_dim(self) -> int:
        """The padded action size: the largest agent's."""
        return max(self.act_dims)

    @property
    def joint_obs_dim(self) -> int:
        return sum(self.obs_dims)

    @property
    def joint_act_dim(self) -> int:
        return sum(self.act_dims)

    @property
    def homogeneous(self) -> bool:
        """Every agent observes and acts with the same sizes (so no row holds padding)."""
        return len(set(self.obs_dims)) == 1 and len(set(self.act_dims)) == 1

    @cached_property
    def joint_obs_index(self) -> tuple[int, ...]:
        """Where the joint observation's entries sit in a flattened [n_agents * obs_dim] row."""
        return _unpadded(self.obs_dims, self.obs_dim)

    @cached_property
    def joint_act_index(self) -> tuple[int, ...]:
        """Where the joint action's entries sit in a flattened [n_agents * act_dim] row."""
        return _unpadded(self.act_dims, self.act_dim)

    def joint_obs(self, obs: _Array) -> _Array:
        """[..., n_agents, obs_dim] -> [..., joint_obs_dim], numpy arrays or torch tensors alike."""
        return _joint(obs, self.joint_obs_index)

    def joint_action(self, action: _Array) -> _Array:
        """[..., n_agents, act_dim] -> [..., joint_act_dim], numpy arrays or torch tensors alike."""
        return _joint(action, self.joint_act_index)


def _unpadded(sizes: tuple[int, ...], width: int) -> tuple[int, ...]:
    return tuple(i * width + j for i, n in enumerate(sizes) for j in range(n))


def _joint(x: Any, index: tuple[int, ...]) -> Any:
    flat = x.reshape(*x.shape[:-2], x.shape[-2] * x.shape[-1])
    return flat[..., list(index)]


class TeamStep(NamedTuple):
    """One reset or step of a `MultiAgentTaskEnv` as arrays, agents in `possible_agents` order.

    A reset gives the observations, `acted` = `alive` = the agents in the episode, and zeros and False for
    the rest."""

    obs: np.ndarray
    """[n_agents, obs_dim] float32: each agent that acted its observation (its final one if it left in this
    step), zero-padded to obs_dim; zeros for an agent that had already left."""
    joint_obs: np.ndarray
    """[joint_obs_dim] float32: the centralized critic's view, `Team.joint_obs(obs)`."""
    acted: np.ndarray
    """[n_agents] bool: the agents whose action this step took (the mask of this transition)."""
    alive: np.ndarray
    """[n_agents] bool: the agents still in the episode, which act in the next step."""
    rewards: np.ndarray
    """[n_agents] float64: each agent's reward (0 for an agent that did not act)."""
    reward: float
    """The team reward: the task's reduction of the rewards of the agents that acted."""
    terminations: np.ndarray
    """[n_agents] bool, each agent's `terminated` (False for an agent that did not act)."""
    truncations: np.ndarray
    """[n_agents] bool, each agent's `truncated` (False for an agent that did not act)."""
    terminated: bool
    """The team's episode ended, every agent that acted in this step terminated: nothing to bootstrap."""
    truncated: bool
    """The team's episode ended otherwise (a time limit): bootstrap from `obs`."""
    infos: dict[str, dict[str, Any]]


def reduce_rewards(rewards: Mapping[str, float], reduction: TeamReward) -> float:
    """The team reward of one step: the `sum` or the `mean` of the rewards of the agents that acted."""
    values = [rewards[a] for a in rewards]
    if not values:
        return 0.0
    return float(np.sum(values) if reduction == "sum" else np.mean(values))


def _box(space: Any, what: str) -> gym.spaces.Box:
    if not isinstance(space, gym.spaces.Box):
        raise TypeError(f"{what}: only Box spaces are supported, got {space}")
    return space


def _holding_zero(space: gym.spaces.Box) -> tuple[np.ndarray, np.ndarray]:
    """An agent's flat float32 observation bounds (upstream's, as `flat_box` rounds them), widened where
    needed to hold 0: what a joint observation holds for an agent out of play."""
    flat = flat_box([space])
    return np.minimum(flat.low, 0.0), np.maximum(flat.high, 0.0)


def _flat_obs(value: Any) -> np.ndarray:
    """One agent's observation as a fresh flat float32 array (upstream buffers are never handed out)."""
    return np.array(value, dtype=np.float32).reshape(-1)


def _copy_infos(infos: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """Per-agent infos as fresh dicts: PettingZoo hands out the same dict objects at every call."""
    return {agent: dict(info) for agent, info in infos.items()}


class MultiAgentTaskEnv:
    """A PettingZoo parallel env (`self.env`) in the multi-agent task interface (the module docstring)."""

    def __init__(self, env: ParallelEnv, spec: TaskSpec, seed: int | None) -> None:
        if spec.team_reward is None:
            raise TypeError(f"task {spec.id} declares no team_reward: it is not a multi-agent task")
        self.env = env
        self.task = spec
        self._seed = None if seed is None else int(seed)
        self._reset_once = False
        self.possible_agents: tuple[str, ...] = tuple(env.possible_agents)
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self._alive: set[str] = set()  # the agents in the episode (none before the first reset)

        self._obs_spaces: dict[str, gym.spaces.Box] = {}
        self._act_spaces: dict[str, gym.spaces.Box] = {}
        self._low: dict[str, np.ndarray] = {}
        self._half_range: dict[str, np.ndarray] = {}
        self._act_upstream: dict[str, gym.spaces.Box] = {}
        for i, a in enumerate(self.possible_agents):
            obs = _box(env.observation_space(a), f"task {spec.id}, agent {a}'s observation")
            act = _box(env.action_space(a), f"task {spec.id}, agent {a}'s action")
            if not (np.all(np.isfinite(act.low)) and np.all(np.isfinite(act.high))):
                raise TypeError(f"task {spec.id}, agent {a}: action bounds must be finite, got {act}")
            flat = flat_box([obs])  # upstream's bounds
            self._obs_spaces[a] = gym.spaces.Box(
                flat.low, flat.high, dtype=np.float32, seed=self._space_rng(i, 0)
            )
            self._act_spaces[a] = gym.spaces.Box(
                -1.0, 1.0, (math.prod(act.shape),), np.float32, seed=self._space_rng(i, 1)
            )
            self._act_upstream[a] = act
            self._low[a] = act.low.astype(np.float64).reshape(-1)
            self._half_range[a] = (act.high.astype(np.float64).reshape(-1) - self._low[a]) / 2.0
        self.team = Team(
            self.possible_agents,
            tuple(int(self._obs_spaces[a].shape[0]) for a in self.possible_agents),
            tuple(int(self._act_spaces[a].shape[0]) for a in self.possible_agents),
            spec.team_reward,
        )
        self.episode_return = 0.0
        self.agent_returns = np.zeros(self.team.n_agents)

    def _space_rng(self, agent: int, which: int) -> np.random.Generator | None:
        """Each agent's observation and action spaces draw from a stream of their own, fixed by the seed."""
        return None if self._seed is None else np.random.default_rng([self._seed, agent, which])

    def __str__(self) -> str:
        return f"<MultiAgentTaskEnv {self.task.id} of {self.env}>"

    # --- PettingZoo's parallel API ------------------------------------------------------------------

    @property
    def agents(self) -> list[str]:
        """The agents still in the episode, in agent order."""
        return [a for a in self.possible_agents if a in self._alive]

    @property
    def num_agents(self) -> int:
        return len(self._alive)

    @property
    def max_num_agents(self) -> int:
        return len(self.possible_agents)

    @property
    def unwrapped(self) -> MultiAgentTaskEnv:
        """Itself, as PettingZoo's `ParallelEnv.unwrapped` is (its API test reads it)."""
        return self

    def observation_space(self, agent: str) -> gym.spaces.Box:
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> gym.spaces.Box:
        return self._act_spaces[agent]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        if seed is None and not self._reset_once:
            seed = self._seed
        self._reset_once = True
        obs, infos = self.env.reset(seed=seed, options=options)
        self._alive = set(self.env.agents)
        self.episode_return = 0.0
        self.agent_returns = np.zeros(self.team.n_agents)
        return {a: _flat_obs(o) for a, o in obs.items()}, _copy_infos(infos)

    def step(
        self, actions: Mapping[str, Any]
    ) -> tuple[
        dict[str, np.ndarray],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        unknown = sorted(set(actions) - set(self.possible_agents))
        missing = sorted(self._alive - set(actions))
        if unknown or missing:
            raise ValueError(
                f"task {self.task.id}: actions for {', '.join(unknown) or 'no'} unknown agents and none for "
                f"{', '.join(missing) or 'no'} agents in the episode (agents: {', '.join(self.agents)})"
            )
        obs, rewards, terms, truncs, infos = self.env.step(
            {a: self._upstream_action(a, actions[a]) for a in self.agents}
        )
        rewards = {a: float(r) for a, r in rewards.items()}
        terms = {a: bool(t) for a, t in terms.items()}
        truncs = {a: bool(t) for a, t in truncs.items()}
        # An agent that reported its end has left, whatever the upstream list still says.
        self._alive = {a for a in self.env.agents if not (terms.get(a) or truncs.get(a))}
        self.episode_return += reduce_rewards(rewards, self.team.team_reward)
        for a, r in rewards.items():
            self.agent_returns[self._index[a]] += r
        return {a: _flat_obs(o) for a, o in obs.items()}, rewards, terms, truncs, _copy_infos(infos)

    def team_reward(self, rewards: Mapping[str, float]) -> float:
        """The team reward of a step from its per-agent rewards (the task's declared reduction)."""
        return reduce_rewards(rewards, self.team.team_reward)

    def close(self) -> None:
        self.env.close()

    def _upstream_action(self, agent: str, action: Any) -> np.ndarray:
        space = self._act_upstream[agent]
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(-1), -1.0, 1.0)
        a = self._low[agent] + (a + 1.0) * self._half_range[agent]
        return a.reshape(space.shape).astype(space.dtype, copy=False)

    # --- the learner's arrays -----------------------------------------------------------------------

    def reset_arrays(self, seed: int | None = None, options: dict[str, Any] | None = None) -> TeamStep:
        """`reset` as arrays: observations of the agents in the episode, both masks their presence."""
        obs, infos = self.reset(seed=seed, options=options)
        alive = self._mask(self._alive)
        return self._team_step(obs, alive, alive, {}, {}, {}, infos, terminated=False, truncated=False)

    def step_arrays(self, actions: np.ndarray) -> TeamStep:
        """`step` with actions [n_agents, act_dim] (rows of agents that have left are ignored) as arrays."""
        actions = np.asarray(actions)
        expected = (self.team.n_agents, self.team.act_dim)
        if actions.shape != expected:
            raise ValueError(f"task {self.task.id}: actions must be {expected}, got {actions.shape}")
        acted = self._mask(self._alive)
        dims = self.team.act_dims
        obs, rewards, terms, truncs, infos = self.step(
            {a: actions[self._index[a], : dims[self._index[a]]] for a in self.agents}
        )
        alive = self._mask(self._alive)
        over = not alive.any()
        terminated = over and all(terms.get(a, False) for a in self.possible_agents if acted[self._index[a]])
        truncated = over and not terminated
        return self._team_step(obs, acted, alive, rewards, terms, truncs, infos, terminated, truncated)

    def _mask(self, agents: set[str]) -> np.ndarray:
        return np.array([a in agents for a in self.possible_agents], dtype=bool)

    def _team_step(
        self,
        obs: Mapping[str, np.ndarray],
        acted: np.ndarray,
        alive: np.ndarray,
        rewards: Mapping[str, float],
        terms: Mapping[str, bool],
        truncs: Mapping[str, bool],
        infos: dict[str, dict[str, Any]],
        terminated: bool,
        truncated: bool,
    ) -> TeamStep:
        team, n = self.team, self.team.n_agents
        stacked = np.zeros((n, team.obs_dim), np.float32)
        for a, o in obs.items():
            stacked[self._index[a], : o.shape[0]] = o
        per_agent = np.zeros(n)
        term, trunc = np.zeros(n, bool), np.zeros(n, bool)
        for a, r in rewards.items():
            i = self._index[a]
            per_agent[i], term[i], trunc[i] = r, terms.get(a, False), truncs.get(a, False)
        return TeamStep(
            obs=stacked,
            joint_obs=team.joint_obs(stacked),
            acted=acted,
            alive=alive,
            rewards=per_agent,
            reward=reduce_rewards(rewards, team.team_reward),
            terminations=term,
            truncations=trunc,
            terminated=terminated,
            truncated=truncated,
            infos=infos,
        )


class CentralizedParallelEnv(gym.Env):
    """A PettingZoo parallel env as one gymnasium env under a centralized controller (`make_env`).

    The observation is every agent's observation concatenated in `possible_agents` order (an agent that is
    gone contributes zeros), the action is every agent's Box action concatenated in the same order (the
    `TaskEnv` around it maps [-1, 1] onto those bounds), and the reward is the task's team reward
    (`team_reward`). The episode is `terminated` when any agent terminates and `truncated` when any is
    truncated (and none terminated) or no agent is left. Per-agent infos are kept under `info["agents"]`.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, env: ParallelEnv, reduction: TeamReward) -> None:
        self.env = env
        self.reduction = reduction
        self.agents = tuple(env.possible_agents)
        obs_spaces = [_box(env.observation_space(a), f"agent {a}'s observation") for a in self.agents]
        act_spaces = [_box(env.action_space(a), f"agent {a}'s action") for a in self.agents]
        self._obs_sizes = [math.prod(s.shape) for s in obs_spaces]
        self._act_sizes = [math.prod(s.shape) for s in act_spaces]
        self._act_shapes = [s.shape for s in act_spaces]
        self._act_dtypes = [s.dtype for s in act_spaces]
        bounds = [_holding_zero(s) for s in obs_spaces]  # an agent that is gone contributes zeros
        self.observation_space = gym.spaces.Box(
            np.concatenate([low for low, _ in bounds]),
            np.concatenate([high for _, high in bounds]),
            dtype=np.float32,
        )
        self.action_space = gym.spaces.Box(
            np.concatenate([s.low.reshape(-1) for s in act_spaces]),
            np.concatenate([s.high.reshape(-1) for s in act_spaces]),
            dtype=np.float32,
        )

    def _flat(self, obs: Mapping[str, Any]) -> np.ndarray:
        parts = [
            _flat_obs(obs[a]) if a in obs else np.zeros(n, np.float32)
            for a, n in zip(self.agents, self._obs_sizes, strict=True)
        ]
        return np.concatenate(parts)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        obs, infos = self.env.reset(seed=seed, options=options)
        return self._flat(obs), {"agents": _copy_infos(infos)}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        flat = np.asarray(action).reshape(-1)
        actions, start = {}, 0
        for a, n, shape, dtype in zip(
            self.agents, self._act_sizes, self._act_shapes, self._act_dtypes, strict=True
        ):
            if a in self.env.agents:
                actions[a] = flat[start : start + n].reshape(shape).astype(dtype)
            start += n
        obs, rewards, terms, truncs, infos = self.env.step(actions)
        terminated = any(terms.values())
        truncated = not terminated and (any(truncs.values()) or not self.env.agents)
        reward = reduce_rewards(rewards, self.reduction)
        return self._flat(obs), reward, terminated, truncated, {"agents": _copy_infos(infos)}

    def close(self) -> None:
        self.env.close()


def team_obs_dim(team: Team) -> int:
    """The size of `TeamEnv`'s flat observation: every agent's padded row, then the in-play mask."""
    return team.n_agents * team.obs_dim + team.n_agents


def team_act_dim(team: Team) -> int:
    """The size of `TeamEnv`'s flat action: every agent's padded action row."""
    return team.n_agents * team.act_dim


def split_team_obs(team: Team, obs: _Array) -> tuple[_Array, _Array]:
    """`TeamEnv`'s flat observation [..., team_obs_dim] as rows [..., n_agents, obs_dim] and the in-play mask
    [..., n_agents] (1.0 for an agent in play, 0.0 for one that has left), numpy arrays or torch tensors."""
    n, width = team.n_agents, team.n_agents * team.obs_dim
    flat: Any = obs
    rows = flat[..., :width]
    return rows.reshape(*rows.shape[:-1], n, team.obs_dim), flat[..., width:]


class TeamEnv(gym.Env):
    """A multi-agent task as one gymnasium env for a learner of the whole team (`make_team_env`): what
    the run loop and its replay buffer store, with each agent's share of it laid out by the team (`Team`).

    - observation [team_obs_dim] float32: every agent's observation row (zero-padded to obs_dim, zeros for
      an agent out of play) in agent order, then the in-play mask: 1.0 for an agent whose row is an
      observation it acts on or bootstraps from. After a step that is every agent that acted and did not
      terminate (one truncated by a time limit stays in play: its state has a value); after a reset every
      agent in the episode. Rows and mask: `split_team_obs`.
    - action [n_agents * act_dim] in [-1, 1]: each agent's row (an agent reads the first entries of its
      row; rows of agents out of play are ignored), `MultiAgentTaskEnv.step_arrays`.
    - reward: the team reward; `terminated` and `truncated` are the team's (`TeamStep`); each agent's reward
      of the step is in `info["agent_rewards"]` ([n_agents], 0 for an agent that did not act).
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, env: MultiAgentTaskEnv, seed: int | None) -> None:
        self.env = env
        self.team = env.team
        self.task = env.task
        team, rng = self.team, (lambda which: None if seed is None else np.random.default_rng([seed, which]))
        # Each agent's row holds its upstream bounds (and 0, for an agent out of play), its padding 0; the
        # in-play mask is 0 or 1.
        low = np.zeros((team.n_agents, team.obs_dim), np.float32)
        high = np.zeros_like(low)
        for i, agent in enumerate(team.agents):
            width = team.obs_dims[i]
            low[i, :width], high[i, :width] = _holding_zero(env.observation_space(agent))
        mask_low, mask_high = np.zeros(team.n_agents, np.float32), np.ones(team.n_agents, np.float32)
        self.observation_space = gym.spaces.Box(
            np.concatenate([low.reshape(-1), mask_low]),
            np.concatenate([high.reshape(-1), mask_high]),
            dtype=np.float32,
            seed=rng(0),
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (team_act_dim(team),), np.float32, seed=rng(1))

    def __str__(self) -> str:
        return f"<TeamEnv {self.task.id} of {self.env.env}>"

    def _observe(self, step: TeamStep, in_play: np.ndarray) -> np.ndarray:
        return np.concatenate([step.obs.reshape(-1), in_play.astype(np.float32)])

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        step = self.env.reset_arrays(seed=seed, options=options)
        return self._observe(step, step.alive), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        team = self.team
        step = self.env.step_arrays(np.asarray(action, np.float32).reshape(team.n_agents, team.act_dim))
        in_play = step.acted & ~step.terminations
        info = {"agent_rewards": step.rewards}
        return self._observe(step, in_play), step.reward, step.terminated, step.truncated, info

    def close(self) -> None:
        self.env.close()
