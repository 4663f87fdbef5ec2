"""`OffPolicyConfig`: the hyperparameters every off-policy actor-critic has, with their range checks (an
algorithm's config extends it). Free of torch, like every config: the driver parses and checks agent specs
without importing the learning code (`viac_bench.learning.offpolicy` re-exports it for plugins)."""

from __future__ import annotations

from dataclasses import dataclass, field

from viac_bench.contracts import KEY_OMITS_DEFAULT, UsageError, check_range


def check_flag(owner: str, name: str, value: object) -> None:
    """A one-line `UsageError` unless `value` is a bool (a spec string parses booleans; code may not)."""
    if not isinstance(value, bool):
        raise UsageError(f"{owner}: {name}={value!r} is not a boolean; valid: true, false")


@dataclass(frozen=True)
class OffPolicyConfig:
    """An off-policy actor-critic's shared hyperparameters (the defaults are TD3's, Fujimoto et al. 2018,
    as the VIAC paper runs it). Errors name the algorithm: the config class's name without `Config`."""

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
    normalize_obs: bool = field(default=False, metadata={KEY_OMITS_DEFAULT: True})  # added after runs
    """Normalize observations (and goals) by running per-entry mean and std, clipped, as OpenAI baselines'
    HER does (`viac_bench.learning.normalization`; the sparse suite's presets turn it on)."""

    @property
    def owner(self) -> str:
        """The algorithm's name in error messages: `TD3Config` -> `td3`."""
        return type(self).__name__.removesuffix("Config").lower()

    def __post_init__(self) -> None:
        owner = self.owner
        check_range(owner, "lr", self.lr, 0.0, low_open=True)
        check_range(owner, "batch_size", self.batch_size, 1)
        check_range(owner, "gamma", self.gamma, 0.0, 1.0, high_open=True)
        check_range(owner, "polyak", self.polyak, 0.0, 1.0, low_open=True)
        check_range(owner, "buffer_size", self.buffer_size, 1)
        check_range(owner, "learning_starts", self.learning_starts, 0)
        check_range(owner, "replay_ratio", self.replay_ratio, 0.0, low_open=True)
        check_flag(owner, "normalize_obs", self.normalize_obs)
        if not self.hidden or min(self.hidden) < 1:
            raise UsageError(f"{owner}: hidden={self.hidden!r} needs at least one layer, each width >= 1")
