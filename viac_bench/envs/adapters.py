"""The standard env interface every task is wrapped into (one layer, so a step pays one call).

- observation: a flat float32 Box whose bounds are the upstream parts' own, flattened and concatenated
  (infinite only where upstream's are). Goal-conditioned Dict observations become `observation` followed by
  `desired_goal` (the goal is the last `goal_dim` entries, `goal_slice`), and both goals are kept in
  `info["achieved_goal"]` / `info["desired_goal"]` at every reset and step for hindsight relabeling, with
  `goal_reward(achieved, desired, info)` delegating to the upstream env's reward (vectorized where it is).
  Other Dict observations are concatenated in the order of the observation space's keys.
- action: Box(-1, 1); clipped there, then mapped affinely onto the upstream bounds (DMC quadruped's are
  uneven).
- `terminated` and `truncated` are passed through apart; never merged into a `done`. An episode is
  truncated at the task's declared `horizon` whatever upstream does: an upstream env with no time limit
  (or a longer one) cannot make a run's training or evaluation episode run on forever.
- `info["success"]` (bool) at every reset and step when the task has a success signal.
- the first `reset()` without a seed uses the seed the env was made with; action and observation spaces are
  seeded too, so `make(seed)` alone fixes everything the env draws. A seed given to `reset` is honoured on
  every family (the builders see to upstream envs that ignore it, such as Meta-World's).

`TaskEnv` is a `gymnasium.Env` of its own, not a wrapper: `env.unwrapped` is the task, so libraries that
inspect the unwrapped env (Stable-Baselines3 takes any env whose unwrapped one has `compute_reward` for a
GoalEnv and asserts a Dict space) see the flat interface; the upstream env is `env.env`. The flat form has
no `compute_reward`. `GoalTaskEnv` (`make_env(spec, seed, goal_env=True)`) is the goal-conditioned form
other libraries expect (Stable-Baselines3's HER, Gymnasium-Robotics' GoalEnv): a Dict observation
`observation` / `achieved_goal` / `desired_goal` and `compute_reward(achieved_goal, desired_goal, info)`,
otherwise the same env.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from viac_bench.envs.spaces import flat_box

if TYPE_CHECKING:
    from viac_bench.contracts import TaskSpec

_GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")


def _flat_size(space: gym.Space[Any]) -> int:
    """How many numbers one sample of a Box space holds."""
    assert space.shape is not None, f"{space} has no shape"
    return math.prod(space.shape)


class TaskEnv(gym.Env):
    """An upstream env (`self.env`) in the standard interface described in the module docstring."""

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, env: gym.Env, spec: TaskSpec, seed: int | None) -> None:
        self.env = env
        self.task = spec
        self._seed = None if seed is None else int(seed)
        self._reset_once = False
        self._t = (
            0  # steps since the last reset: the declared horizon is enforced here, whatever upstream does
        )

        space = env.observation_space
        self._keys: tuple[str, ...] | None = None
        self.goal_dim = 0
        if isinstance(space, gym.spaces.Dict):
            if all(k in space.spaces for k in _GOAL_KEYS):
                self._keys = ("observation", "desired_goal")
                self.goal_dim = _flat_size(space["desired_goal"])
            else:
                self._keys = tuple(space.spaces)
            parts = [space[k] for k in self._keys]
            if not all(isinstance(p, gym.spaces.Box) for p in parts):
                raise TypeError(f"task {spec.id}: every observation part must be a Box, got {space}")
        elif isinstance(space, gym.spaces.Box):
            parts = [space]
        else:
            raise TypeError(f"task {spec.id}: unsupported observation space {space}")
        self.observation_space = flat_box(parts, seed=self._seed)

        act = env.action_space
        if not isinstance(act, gym.spaces.Box) or len(act.shape) != 1:
            raise TypeError(f"task {spec.id}: needs a flat Box action space, got {act}")
        if not (np.all(np.isfinite(act.low)) and np.all(np.isfinite(act.high))):
            raise TypeError(f"task {spec.id}: action bounds must be finite, got {act}")
        self._low = act.low.astype(np.float64)
        self._half_range = (act.high.astype(np.float64) - self._low) / 2.0
        self._rescale = not (np.all(act.low == -1.0) and np.all(act.high == 1.0))
        self._act_dtype = act.dtype
        self.action_space = gym.spaces.Box(-1.0, 1.0, act.shape, np.float32, seed=self._seed)
        self._success_key = spec.success_key

    def __str__(self) -> str:
        return f"<TaskEnv {self.task.id} of {self.env}>"

    @property
    def goal_slice(self) -> slice | None:
        """Where the desired goal sits in the flat observation (None for tasks without goals)."""
        n = _flat_size(self.observation_space)
        return slice(n - self.goal_dim, n) if self.goal_dim else None

    def goal_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """The upstream goal-conditioned reward (batched over leading axes where upstream supports it)."""
        if not self.goal_dim:
            raise TypeError(f"task {self.task.id} is not goal-conditioned")
        upstream: Any = self.env.unwrapped  # a Gymnasium-Robotics GoalEnv
        return upstream.compute_reward(achieved_goal, desired_goal, info)

    def goal_terminated(self, achieved_goal: np.ndarray, desired_goal: np.ndarray) -> np.ndarray:
        """The upstream `compute_terminated` of each row of a batch [N, goal_dim] -> [N] bool.

        Row by row: Gymnasium-Robotics' maze version reduces over the whole array, so a batched call would
        be silently wrong. Only for tasks tagged `terminates-on-success` (`viac_bench.contracts`), whose
        upstream
        method is a pure function of the goals (a continuing maze's would draw a new goal).
        """
        if not self.goal_dim:
            raise TypeError(f"task {self.task.id} is not goal-conditioned")
        upstream: Any = self.env.unwrapped
        fn = upstream.compute_terminated
        a = np.asarray(achieved_goal).reshape(-1, self.goal_dim)
        d = np.asarray(desired_goal).reshape(-1, self.goal_dim)
        return np.fromiter((bool(fn(x, y, None)) for x, y in zip(a, d, strict=True)), bool, len(a))

    def _observe(self, obs: Any, info: dict[str, Any]) -> Any:
        """The observation in this env's form (a fresh array: upstream buffers are never handed out)."""
        if self._keys is None:
            return np.array(obs, dtype=np.float32).reshape(-1)
        if self.goal_dim:
            info["achieved_goal"] = np.array(obs["achieved_goal"], dtype=np.float32).reshape(-1)
            info["desired_goal"] = np.array(obs["desired_goal"], dtype=np.float32).reshape(-1)
        return np.concatenate([np.asarray(obs[k], dtype=np.float32).reshape(-1) for k in self._keys])

    def _info(self, info: dict[str, Any], stepped: bool) -> dict[str, Any]:
        info = dict(info)
        key = self._success_key
        if key is not None:
            if key in info:
                info["success"] = bool(info[key])
            elif stepped:  # never report a silent "no success" for a signal the env does not give
                raise RuntimeError(
                    f"task {self.task.id} declares success key {key!r}, but the env's step info lacks it "
                    f"(keys: {', '.join(sorted(info)) or 'none'})"
                )
            else:  # most envs report success only once they have stepped
                info["success"] = False
        return info

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        if seed is None and not self._reset_once:
            seed = self._seed
        self._reset_once = True
        super().reset(seed=seed)  # this env's own np_random, which Gymnasium's checker inspects
        self._t = 0
        obs, info = self.env.reset(seed=seed, options=options)
        info = self._info(info, stepped=False)
        return self._observe(obs, info), info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(self.action_space.shape), -1.0, 1.0)
        if self._rescale:
            a = self._low + (a + 1.0) * self._half_range
        obs, reward, terminated, truncated, info = self.env.step(a.astype(self._act_dtype, copy=False))
        info = self._info(info, stepped=True)
        self._t += 1
        # The task's declared horizon is a time limit of the task itself: an upstream env without one (or
        # with a longer one) is cut there, so no episode of training or evaluation runs on forever.
        truncated = bool(truncated) or (self._t >= self.task.horizon and not terminated)
        return self._observe(obs, info), float(reward), bool(terminated), truncated, info

    def close(self) -> None:
        self.env.close()


class GoalTaskEnv(TaskEnv):
    """The goal-conditioned form of a task: a Dict observation with `observation`, `achieved_goal` and
    `desired_goal` (float32, flat each, with upstream's bounds) and `compute_reward`, as
    Stable-Baselines3's HER and Gymnasium-Robotics' GoalEnv expect. Actions, rewards,
    `terminated`/`truncated`, success and seeding are the flat form's."""

    def __init__(self, env: gym.Env, spec: TaskSpec, seed: int | None) -> None:
        super().__init__(env, spec, seed)
        if not self.goal_dim:
            raise TypeError(f"task {spec.id} has no achieved/desired goals: it has no goal-conditioned form")
        up = env.observation_space
        assert isinstance(up, gym.spaces.Dict)
        self.observation_space = gym.spaces.Dict({k: flat_box([up[k]]) for k in _GOAL_KEYS}, seed=self._seed)

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """The reward of reaching `achieved_goal` when `desired_goal` is asked (batched over leading axes)."""
        return self.goal_reward(achieved_goal, desired_goal, info)

    def _observe(self, obs: Any, info: dict[str, Any]) -> dict[str, np.ndarray]:
        return {k: np.array(obs[k], dtype=np.float32).reshape(-1) for k in _GOAL_KEYS}
