"""The flat observation space of the task interface, shared by the single-agent (`viac_bench.envs`) and
multi-agent (`viac_bench.envs.multiagent`) adapters, which do not import each other."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np


def flat_box(parts: list[Any], seed: int | None = None) -> gym.spaces.Box:
    """The flat float32 Box of the parts' samples concatenated in order, each entry with its part's bounds.

    The bounds are rounded to float32 as the observations are (rounding keeps order, so a value within its
    part's bounds stays within them); a finite float64 bound beyond float32's range becomes infinite.
    """
    with np.errstate(over="ignore"):
        low = np.concatenate([np.asarray(p.low).reshape(-1).astype(np.float32) for p in parts])
        high = np.concatenate([np.asarray(p.high).reshape(-1).astype(np.float32) for p in parts])
    return gym.spaces.Box(low, high, dtype=np.float32, seed=seed)
