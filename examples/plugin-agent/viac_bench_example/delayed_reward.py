"""The delayed-reward wrapper of the `delayed` suite (imports gymnasium: loaded when an env is made)."""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym


class DelayedReward(gym.Wrapper):
    """Withholds rewards and pays their sum every `delay` steps and at the episode's end.

    The reward of step t is 0 unless t is the delay-th step since the last payment, or the episode ends
    there (terminated or truncated): then it is the sum of the rewards withheld since the last payment,
    this step's included. An episode's return is therefore unchanged; only when it is credited changes. The
    observation is left as it is, so the task is not Markov in the reward (the sum withheld is hidden), as in
    the delayed MuJoCo tasks of the literature (e.g. Zheng et al. 2018, Oh et al. 2018).
    """

    def __init__(self, env: gym.Env, delay: int) -> None:
        super().__init__(env)
        if delay < 1:
            raise ValueError(f"delay must be >= 1, got {delay}")
        self.delay = delay
        self._withheld, self._since = 0.0, 0

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self._withheld, self._since = 0.0, 0
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._withheld += float(reward)
        self._since += 1
        paid = 0.0
        if self._since == self.delay or terminated or truncated:
            paid, self._withheld, self._since = self._withheld, 0.0, 0
        info = {**info, "undelayed_reward": float(reward)}
        return obs, paid, terminated, truncated, info
