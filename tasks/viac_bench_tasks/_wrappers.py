"""Wrappers the builders put around upstream envs, and the adapter of PettingZoo parallel envs to one env
(this module imports gymnasium: only builders import it)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding


class SeedsResets(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Seeds the base env's generator from `reset(seed=...)` before resetting it.

    For upstream envs that ignore a reset's seed and draw from their generator before it could be seeded
    (Meta-World's MT1 picks the episode's goal variation first, and `SawyerXYZEnv.reset` drops the seed).
    """

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        if seed is not None:
            self.env.unwrapped.np_random, _ = seeding.np_random(seed)
        return self.env.reset(seed=seed, options=options)


class CentralizedParallelEnv(gym.Env):
    """A PettingZoo parallel env as one gymnasium env under a centralized controller.

    Multi-agent tasks enter the one task interface this way: the observation is every agent's observation
    concatenated in `possible_agents` order (an agent that is gone contributes zeros), the action is every
    agent's Box action concatenated in the same order, and the reward is the mean over agents (with a
    shared team reward, as in multiwalker, that is the team reward itself). The episode is `terminated` when
    any agent terminates and `truncated` when any is truncated (and none terminated) or no agent is left.
    Per-agent infos are kept under `info["agents"]`.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, env: Any) -> None:
        self.env = env
        self.agents = tuple(env.possible_agents)
        obs_spaces = [env.observation_space(a) for a in self.agents]
        act_spaces = [env.action_space(a) for a in self.agents]
        for a, o, s in zip(self.agents, obs_spaces, act_spaces, strict=True):
            if not (isinstance(o, gym.spaces.Box) and isinstance(s, gym.spaces.Box)):
                raise TypeError(f"agent {a}: only Box spaces can be centralized, got {o} and {s}")
        self._obs_sizes = [int(np.prod(s.shape)) for s in obs_spaces]
        self._act_sizes = [int(np.prod(s.shape)) for s in act_spaces]
        self._act_shapes = [s.shape for s in act_spaces]
        self._act_dtypes = [s.dtype for s in act_spaces]
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (sum(self._obs_sizes),), np.float32)
        self.action_space = gym.spaces.Box(
            np.concatenate([s.low.reshape(-1) for s in act_spaces]),
            np.concatenate([s.high.reshape(-1) for s in act_spaces]),
            dtype=np.float32,
        )

    def _flat(self, obs: dict[str, Any]) -> np.ndarray:
        parts = [
            np.asarray(obs[a], np.float32).reshape(-1) if a in obs else np.zeros(n, np.float32)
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
        reward = float(np.mean([rewards[a] for a in rewards])) if rewards else 0.0
        terminated = any(terms.values())
        truncated = not terminated and (any(truncs.values()) or not self.env.agents)
        return self._flat(obs), reward, terminated, truncated, {"agents": _copy_infos(infos)}

    def close(self) -> None:
        self.env.close()


def _copy_infos(infos: dict[str, Any]) -> dict[str, Any]:
    """Per-agent infos as fresh dicts: PettingZoo hands out the same dict objects at every call."""
    return {agent: dict(info) for agent, info in infos.items()}
