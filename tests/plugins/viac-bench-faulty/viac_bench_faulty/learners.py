"""The faulty agents' code: the built-in TD3, broken in one place each."""

from typing import Any

import numpy as np
from viac_bench_agents.td3 import TD3


class NanActions(TD3):
    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        return np.full_like(super().act(obs, explore), np.nan)


class RaisingUpdate(TD3):
    def update(self, batch: Any) -> dict[str, Any]:
        raise RuntimeError("CUBLAS_STATUS_EXECUTION_FAILED when calling cublasSgemm")
