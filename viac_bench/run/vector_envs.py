"""A group's envs as one `gymnasium.vector` env (`make_envs`): the S envs of one task, stepped one after the
other in this process or each in a worker process of its own, with the same results either way. Torch-free,
so an env worker process imports only what the task's env needs.

Training envs autoreset within a step (gymnasium's SAME_STEP mode): an env whose episode ended is reset,
unseeded, in the step that ended it, and that step's real next observation and info come back in the infos
(`transition_of`), so a stored transition is the one the episode ended with. Evaluation envs never autoreset:
each evaluation episode starts with a seeded reset of them all, and an env whose episode ended holds still
until the others end theirs (`_HoldAtEpisodeEnd`).
"""

from __future__ import annotations

import functools
import multiprocessing
from typing import Any, SupportsFloat

import gymnasium
import numpy as np
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv

from viac_bench.contracts import TaskSpec
from viac_bench.envs import make_env, make_team_env
from viac_bench.envs.multiagent import Team, TeamEnv

#: A group's envs as one vector env: stepped in this process, or in worker processes.
VectorEnvs = SyncVectorEnv | AsyncVectorEnv
#: The info key in which an evaluation env tells that its episode ended (`_HoldAtEpisodeEnd`).
EPISODE_ENDED = "episode_ended"


def run_env(task: TaskSpec, seed: int, team: bool = False) -> gymnasium.Env:
    """The env a run of `task` steps: `make_env(task, seed)`, or with `team` (an agent that learns a
    multi-agent task's team, `AgentSpec.learns_team`) the task's `TeamEnv` (`make_team_env(task, seed)`)."""
    return make_team_env(task, seed) if team else make_env(task, seed)


def team_of(env: gymnasium.Env) -> Team | None:
    """The team a multi-agent task's `TeamEnv` lays out (what a team learner is built with, `team=`); None
    for any other env."""
    return env.team if isinstance(env, TeamEnv) else None


def make_envs(
    task: TaskSpec, seeds: list[int], env_workers: int = 0, evaluation: bool = False, team: bool = False
) -> VectorEnvs:
    """One vector env of `run_env(task, seed, team)` for each of `seeds`: training envs, or with `evaluation`
    envs that hold still once their episode ended. `env_workers` 0: they step one after the other in this
    process (SyncVectorEnv); N >= 1: each env steps in a worker process of its own (AsyncVectorEnv, started
    with `spawn`), at most N at once (N >= S: all at once)."""
    if env_workers < 0:
        raise ValueError(f"env_workers must be >= 0, got {env_workers}")
    mode = AutoresetMode.DISABLED if evaluation else AutoresetMode.SAME_STEP
    fns = [functools.partial(_make, task, s, evaluation, team) for s in seeds]
    if env_workers == 0:
        return SyncVectorEnv(fns, autoreset_mode=mode)
    if multiprocessing.current_process().daemon:
        raise ValueError("env_workers needs worker processes, which a daemonic process cannot start: use 0")
    cap = None if env_workers >= len(seeds) else env_workers
    return AsyncVectorEnv(fns, context="spawn", autoreset_mode=mode, max_concurrency=cap)


def _make(task: TaskSpec, seed: int, evaluation: bool, team: bool) -> gymnasium.Env:
    env = run_env(task, seed, team)
    return _HoldAtEpisodeEnd(env) if evaluation else env


def info_of(infos: dict[str, Any], k: int) -> dict[str, Any]:
    """Env k's info out of a vector env's infos (each key batched over the envs, with a mask `_key` of the
    envs that gave it)."""
    out: dict[str, Any] = {}
    for key, value in infos.items():
        mask = infos.get(f"_{key}")
        if mask is not None and mask[k]:
            out[key] = info_of(value, k) if isinstance(value, dict) else value[k]
    return out


def transition_of(
    next_obs: np.ndarray, ended: bool, infos: dict[str, Any], k: int, with_info: bool = True
) -> tuple[np.ndarray, dict[str, Any]]:
    """Env k's real next observation and info of a training step. Where the step ended an episode, the env
    was reset within it: `next_obs[k]` is the next episode's first observation, and what the step ended with
    is kept in `infos["final_obs"]` and `infos["final_info"]`. Without `with_info` the info comes back empty
    (unpacking a vector env's infos every step costs time that only goal columns need)."""
    if ended:
        return infos["final_obs"][k], info_of(infos["final_info"], k) if with_info else {}
    return next_obs[k], info_of(infos, k) if with_info else {}


class _HoldAtEpisodeEnd(gymnasium.Wrapper):
    """An evaluation env plays one episode per reset: once it ended, a step leaves the env untouched and gives
    back its last observation, so the seeds of a group evaluate in lockstep and one whose episode ended waits
    for the others (Meta-World, for one, refuses steps past its path length). The end is told in
    `info[EPISODE_ENDED]`, never as terminated or truncated, so the vector env never resets it itself."""

    def __init__(self, env: gymnasium.Env) -> None:
        super().__init__(env)
        self._last: Any = None
        self._ended = False

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self._last, info = self.env.reset(**kwargs)
        self._ended = False
        return self._last, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        if self._ended:
            return self._last, 0.0, False, False, {}
        self._last, reward, terminated, truncated, info = self.env.step(action)
        self._ended = bool(terminated or truncated)
        return self._last, reward, False, False, {**info, EPISODE_ENDED: self._ended}
