"""Every hyperparameter of the built-in algorithms and operators, in one place and free of torch: the
driver parses, checks and lists agent specs from these alone (the learning code is imported only where an
agent is built; `viac_bench_agents.plugins`).

Defaults are the VIAC paper's (arXiv 2406.01423) and Fujimoto et al.'s TD3 and TD7. Ranges are checked in
`__post_init__`, so a spec string, the CLI and code all get the same one-line error.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Literal, Self

from viac_bench.contracts import KEY_OMITS_DEFAULT, UsageError, check_range
from viac_bench.learning.hyperparameters import OffPolicyConfig

PRECISIONS = ("fp32", "bf16")


@dataclass(frozen=True)
class LearnerConfig(OffPolicyConfig):
    """The shared hyperparameters and the precision of `OffPolicyLearner`'s update: what td3, sac and the
    team learners extend."""

    # Left out of run keys at its default: a run keyed without `precision` ran in fp32, and every stored
    # run's config is one (leaderboard/*/results.db).
    precision: str = field(default="fp32", metadata={KEY_OMITS_DEFAULT: True})
    """Matmul precision of the update's forward passes: `fp32`, or `bf16` (autocast: hidden layers in bfloat16
    on fp32 weights, the output layer, losses, gradients and Adam in fp32). bf16 pays where the matmuls are
    large and the CPU has bf16 units (several batched seeds on CPUs with AMX), and costs time at one seed,
    where the casts outweigh the smaller matmuls (measured in benchmarks/results/throughput.md). Its learning
    is checked against SB3 by benchmarks/fidelity.py --impls oursbf16-td3,oursbf16-sac; acting and
    evaluation stay fp32."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.precision not in PRECISIONS:
            raise UsageError(
                f"{self.owner}: precision={self.precision!r} is not one; valid: {', '.join(PRECISIONS)}"
            )


# --- td3 ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TD3Config(LearnerConfig):
    policy_delay: int = 2
    """Critic updates per actor (and target network) update."""
    target_noise: float = 0.2
    """Std of the Gaussian noise on target-policy actions (target policy smoothing)."""
    noise_clip: float = 0.5
    """The target noise is clipped to [-noise_clip, noise_clip]."""
    exploration_noise: float = 0.1
    """Std of the Gaussian noise on acting actions while exploring (actions live in [-1, 1])."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_range("td3", "policy_delay", self.policy_delay, 1)
        check_range("td3", "target_noise", self.target_noise, 0.0)
        check_range("td3", "noise_clip", self.noise_clip, 0.0)
        check_range("td3", "exploration_noise", self.exploration_noise, 0.0)


# --- sac ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SACConfig(LearnerConfig):
    alpha_init: float = 1.0
    """Initial entropy temperature (SB3's and CleanRL's 1.0)."""
    autotune: bool = True
    """Learn the temperature so the policy's entropy tracks `target_entropy`; False keeps alpha_init."""
    target_entropy: float | None = None
    """Entropy the temperature aims at; None means -act_dim (-|A|)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_range("sac", "alpha_init", self.alpha_init, 0.0, low_open=True)


# --- td7 ----------------------------------------------------------------------------------------------


CHECKPOINT_MODES = ("on", "schedule", "off")

#: Why td7 does not batch seeds (`viac_bench.contracts.Deferred.seed_axis_note`).
TD7_SEED_AXIS_NOTE = (
    "each td7 seed trains at the ends of its own episodes, on its own checkpoint decisions and "
    "prioritized buffer, so seeds cannot share one update step"
)


#: The shared hyperparameters (`viac_bench.learning.hyperparameters.OffPolicyConfig`) TD7 has no use for, and
#: what
#: it has in their place. They are no fields of `TD7Config`: a spec that sets one is refused as an unknown td7
#: option, and `TD7Config(...)` refuses it with this reason.
TD7_NOT_USED = {
    "lr": "each network has its own learning rate: actor_lr, critic_lr, encoder_lr",
    "hidden": "each network has its own width: actor_hidden, critic_hidden, encoder_hidden, zs_dim",
    "polyak": "its target networks are hard copies every target_update_every updates",
}


@dataclass(frozen=True)
class TD7Config(OffPolicyConfig):
    """TD7's hyperparameters: sfujim/TD7's (TD7.py's `Hyperparameters`, main.py's arguments), each own field
    naming its source. The shared fields and their range checks are `viac_bench.learning.hyperparameters.
    OffPolicyConfig`'s, whose defaults are TD7's as well (`batch_size` 256, `buffer_size` 1e6, `discount` as
    `gamma` 0.99, one update per env step) but for `learning_starts`; the three TD7 has no use for
    (`TD7_NOT_USED`) are taken out."""

    # A ClassVar annotation takes an inherited field out of the dataclass: no argument, no spec option, no
    # entry in `viac-bench agent td7` or in run keys. (mypy sees the inherited instance field: ignored.)
    lr: ClassVar[float]  # type: ignore[misc]
    hidden: ClassVar[tuple[int, ...]]  # type: ignore[misc]
    polyak: ClassVar[float]  # type: ignore[misc]

    learning_starts: int = 25_000
    """Env steps of uniform random actions before learning (TD7 main.py `timesteps_before_training` 25e3;
    the VIAC code's TD7 1e4 as its README runs it, 5e3 its script's default)."""
    target_update_every: int = 250
    """Updates between hard target updates of actor, critic and encoders (TD7 `target_update_rate`)."""
    policy_delay: int = 2
    """Critic updates per actor update (TD7 `policy_freq`, TD3's delay)."""
    exploration_noise: float = 0.1
    """Std of the Gaussian noise on exploring actions (TD7 `exploration_noise`; actions live in [-1, 1])."""
    target_noise: float = 0.2
    """Std of the noise on target-policy actions (TD7 `target_policy_noise`)."""
    noise_clip: float = 0.5
    """The target noise is clipped to [-noise_clip, noise_clip] (TD7 `noise_clip`)."""
    prioritized: bool = True
    """LAP's prioritized sampling (TD7); false samples uniformly, as the VIAC code's SB3 buffer does."""
    priority_alpha: float = 0.4
    """Exponent of the priorities max(|delta|, min_priority)^alpha (TD7 LAP `alpha`)."""
    min_priority: float = 1.0
    """Floor of |delta| in the priorities and the Huber loss's threshold (TD7 LAP `min_priority`)."""
    checkpoints: Literal["on", "schedule", "off"] = "on"
    """Policy checkpoints. `on`: TD7's (main.py `--use_checkpoints`, its default): updates at the ends of
    assessed episodes, evaluation of the checkpoint. `schedule`: the VIAC code's, the same training schedule
    but evaluation of the current policy. `off`: main.py `--no-use_checkpoints`, an update every env step and
    the current policy evaluated."""
    checkpoint_episodes: int = 20
    """Episodes that assess a policy once `checkpoint_warmup` updates are done; 1 before (TD7
    `max_eps_when_checkpointing`, and its initial `max_eps_before_update` 1)."""
    checkpoint_warmup: int = 750_000
    """Updates after which assessments take `checkpoint_episodes` episodes and the best return so far is
    scaled by `checkpoint_reset_weight` (TD7 `steps_before_checkpointing` 75e4)."""
    checkpoint_reset_weight: float = 0.9
    """The best minimum return is multiplied by this once, at `checkpoint_warmup` (TD7 `reset_weight`)."""
    zs_dim: int = 256
    """Width of the embeddings zs and zsa (TD7 `zs_dim`)."""
    encoder_hidden: int = 256
    """Hidden width of the state and the state-action encoder, two ELU layers each (TD7 `enc_hdim`)."""
    critic_hidden: int = 256
    """Hidden width of each critic, three ELU layers (TD7 `critic_hdim`)."""
    actor_hidden: int = 256
    """Hidden width of the actor, three layers, ReLU after the last two (TD7 `actor_hdim`)."""
    encoder_lr: float = 3e-4
    """Adam learning rate of the encoder (TD7 `encoder_lr`)."""
    critic_lr: float = 3e-4
    """Adam learning rate of the critics (TD7 `critic_lr`)."""
    actor_lr: float = 3e-4
    """Adam learning rate of the actor (TD7 `actor_lr`)."""

    def __new__(cls, *args: Any, **kwargs: Any) -> Self:
        # The generated __init__ would refuse these with a bare TypeError; say why and what is valid instead.
        for name in kwargs.keys() & TD7_NOT_USED.keys():
            valid = ", ".join(sorted(f.name for f in fields(cls)))
            raise UsageError(f"td7: {name} is not a td7 option ({TD7_NOT_USED[name]}); valid: {valid}")
        return super().__new__(cls)

    def __post_init__(self) -> None:
        super().__post_init__()  # the shared fields' checks
        check_range("td7", "target_update_every", self.target_update_every, 1)
        check_range("td7", "policy_delay", self.policy_delay, 1)
        check_range("td7", "exploration_noise", self.exploration_noise, 0.0)
        check_range("td7", "target_noise", self.target_noise, 0.0)
        check_range("td7", "noise_clip", self.noise_clip, 0.0)
        check_range("td7", "priority_alpha", self.priority_alpha, 0.0)
        check_range("td7", "min_priority", self.min_priority, 0.0, low_open=True)
        check_range("td7", "checkpoint_episodes", self.checkpoint_episodes, 1)
        check_range("td7", "checkpoint_warmup", self.checkpoint_warmup, 0)
        check_range("td7", "checkpoint_reset_weight", self.checkpoint_reset_weight, 0.0)
        for name in ("zs_dim", "encoder_hidden", "critic_hidden", "actor_hidden"):
            check_range("td7", name, getattr(self, name), 1)
        for name in ("encoder_lr", "critic_lr", "actor_lr"):
            check_range("td7", name, getattr(self, name), 0.0, low_open=True)
        if self.checkpoints not in CHECKPOINT_MODES:
            raise UsageError(
                f"td7: checkpoints={self.checkpoints!r} is not a mode; valid: {', '.join(CHECKPOINT_MODES)}"
            )


# --- team learners ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TeamConfig:
    """The option every team learner adds to its algorithm's config."""

    share: bool | None = None
    """Parameter sharing: one actor for every agent, its input the agent's observation and one-hot id.
    None: shared where the agents are homogeneous (equal observation and action sizes), else one actor per
    agent."""


@dataclass(frozen=True)
class MATD3Config(TD3Config, TeamConfig):
    """TD3's hyperparameters, and parameter sharing (`share`)."""


@dataclass(frozen=True)
class MASACConfig(SACConfig, TeamConfig):
    """SAC's hyperparameters (`target_entropy` None: minus the team's action entries), and `share`."""


@dataclass(frozen=True)
class ITD3Config(TD3Config, TeamConfig):
    """TD3's hyperparameters, and parameter sharing (`share`: the actor's and the critics')."""


@dataclass(frozen=True)
class ISACConfig(SACConfig, TeamConfig):
    """SAC's hyperparameters (`target_entropy` None: minus each agent's own action entries), and `share`."""


# --- operators ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class NoneConfig:
    """The plain algorithm has no operator options."""


@dataclass(frozen=True)
class ExpectileConfig:
    tau: float = 0.75
    """Expectile of the target the critics fit; in (0, 1); 0.5 is the plain (halved) MSE."""

    def __post_init__(self) -> None:
        check_range("expectile", "tau", self.tau, 0.0, 1.0, low_open=True, high_open=True)


RANK_PRECISIONS = ("bf16", "fp32")


@dataclass(frozen=True)
class BonConfig:
    n: int = 64
    """Candidate target-policy actions per next state (the paper reports 64)."""
    resample: bool = False
    """The public code's variant: re-noise the best candidate (TD3: fresh clipped target noise) and bootstrap
    from that action instead of from the best candidate's value (the paper's definition)."""
    rank: str = "fp32"
    """Precision in which the n candidates are ranked: `fp32` (the definition: the exact argmax) or `bf16`,
    an opt-in approximation (autocast), faster where bf16 matmuls are (CPUs with AMX or AVX512-BF16, GPUs):
    the n x B critic evaluations of the ranking dominate the update (benchmarks/results/throughput.md). The
    bootstrap value is always the fp32 min-Q (soft value) of the chosen action, so bf16 can only change which
    of two candidates whose values agree to bf16's rounding is taken, never the precision of the target. Runs
    stored when bf16 was the default keep `rank: bf16` in their config and are stored as `bon:rank=bf16`
    (`viac_bench.core.agentspec.restate` names them so)."""

    def __post_init__(self) -> None:
        check_range("bon", "n", self.n, 1)
        if self.rank not in RANK_PRECISIONS:
            raise UsageError(
                f"bon: rank={self.rank!r} is not a precision; valid: {', '.join(RANK_PRECISIONS)}"
            )


@dataclass(frozen=True)
class PgConfig:
    k: int = 1
    """Adam steps taken by the policy copy on each update's batch."""

    def __post_init__(self) -> None:
        check_range("pg", "k", self.k, 1)
