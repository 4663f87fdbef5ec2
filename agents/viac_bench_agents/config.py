"""Hyperparameters TD3 and SAC share (one frozen dataclass; each algorithm's config extends it).

Defaults are the VIAC paper's (arXiv 2406.01423) and Fujimoto et al.'s TD3: DESIGN.md section 3. Ranges
are checked in `__post_init__`, so a spec string, the CLI and code all get the same one-line error.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from viac_bench.api import KEY_OMITS_DEFAULT, UsageError, check_range

PRECISIONS = ("fp32", "bf16")


@dataclass(frozen=True)
class OffPolicyConfig:
    lr: float = 3e-4
    """Adam learning rate of the actor and the critics."""
    hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of every MLP (ReLU); written `256x256` in a spec."""
    batch_size: int = 256
    """Transitions per gradient update."""
    gamma: float = 0.99
    """Discount factor."""
    polyak: float = 0.005
    """Target networks move this fraction of the way to the online ones after each (actor) update."""
    buffer_size: int = 1_000_000
    """Replay capacity in transitions (the loop allocates at most the run's env steps)."""
    learning_starts: int = 10_000
    """Env steps of uniform random actions before the first update (the paper's 1e4; their code 5e3)."""
    replay_ratio: float = 1.0
    """Gradient updates per env step; fractional or > 1 (the paper's compute-matched baseline, Fig. 7)."""
    precision: str = field(default="fp32", metadata={KEY_OMITS_DEFAULT: True})  # added after runs were stored
    """Matmul precision of the update's forward passes: `fp32`, or `bf16` (autocast: hidden layers in bfloat16
    on fp32 weights, the output layer, losses, gradients and Adam in fp32). bf16 about halves the update of
    several batched seeds on CPUs with AMX (benchmarks/results/throughput.md) and is checked against SB3 by
    benchmarks/fidelity.py --impls oursbf16-td3,oursbf16-sac; acting and evaluation stay fp32."""

    def __post_init__(self) -> None:
        owner = type(self).__name__.removesuffix("Config").lower()  # "td3", "sac"
        check_range(owner, "lr", self.lr, 0.0, low_open=True)
        check_range(owner, "batch_size", self.batch_size, 1)
        check_range(owner, "gamma", self.gamma, 0.0, 1.0, high_open=True)
        check_range(owner, "polyak", self.polyak, 0.0, 1.0, low_open=True)
        check_range(owner, "buffer_size", self.buffer_size, 1)
        check_range(owner, "learning_starts", self.learning_starts, 0)
        check_range(owner, "replay_ratio", self.replay_ratio, 0.0, low_open=True)
        if self.precision not in PRECISIONS:
            raise UsageError(
                f"{owner}: precision={self.precision!r} is not one; valid: {', '.join(PRECISIONS)}"
            )
        if not self.hidden or min(self.hidden) < 1:
            raise UsageError(f"{owner}: hidden={self.hidden!r} needs at least one layer, each width >= 1")
