"""Wrappers the builders put around upstream envs (this module imports gymnasium: only builders import it)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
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
