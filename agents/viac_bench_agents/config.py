"""Hyperparameters TD3 and SAC share: the ground floor's `OffPolicyConfig` and the update's precision.

Defaults are the VIAC paper's (arXiv 2406.01423) and Fujimoto et al.'s TD3: DESIGN.md section 3. Ranges
are checked in `__post_init__`, so a spec string, the CLI and code all get the same one-line error.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from viac_bench import offpolicy
from viac_bench.api import KEY_OMITS_DEFAULT, UsageError

PRECISIONS = ("fp32", "bf16")


@dataclass(frozen=True)
class OffPolicyConfig(offpolicy.OffPolicyConfig):
    precision: str = field(default="fp32", metadata={KEY_OMITS_DEFAULT: True})  # added after runs were stored
    """Matmul precision of the update's forward passes: `fp32`, or `bf16` (autocast: hidden layers in bfloat16
    on fp32 weights, the output layer, losses, gradients and Adam in fp32). bf16 about halves the update of
    several batched seeds on CPUs with AMX (benchmarks/results/throughput.md) and is checked against SB3 by
    benchmarks/fidelity.py --impls oursbf16-td3,oursbf16-sac; acting and evaluation stay fp32."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.precision not in PRECISIONS:
            raise UsageError(
                f"{self.owner}: precision={self.precision!r} is not one; valid: {', '.join(PRECISIONS)}"
            )
