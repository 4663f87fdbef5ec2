"""What a run reports, as plain data: the loop's records (`viac_bench.run.loop` yields them) and the events a
worker sends the driver (`viac_bench.run.worker` emits them; the driver alone stores them).

Typed, and free of torch and numpy: the driver, the reporters, the trackers and the CLI import it cheaply.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class EvalRecord:
    """One evaluation of the deterministic policy."""

    step: int
    """Env steps of training done when the evaluation ran."""
    updates: int
    returns: list[float]
    lengths: list[int]
    successes: list[bool] | None
    """Success at any step of each episode; None when the task has no success signal."""
    q_bias: float
    """Mean over evaluation states of Q(s, a) - discounted Monte-Carlo return from s."""
    wall_s: float
    """Seconds since the run (this call of run_one) started."""
    policy: dict[str, Any] | None = None
    """Which policy ran, from agents that evaluate another one than they train (`evaluation_policy()`;
    TD7: its checkpoint, e.g. `{"policy": "checkpoint", "updates": 38000, ...}`); None: the current one."""
    agent_returns: list[list[float]] | None = None
    """Multi-agent tasks: per evaluation episode (as `returns`), each agent's own return, in the task's
    agent order (`possible_agents`); `returns` holds the team's. None for single-agent tasks."""

    # numpy imported where a mean is taken, not with the module: the CLI starts without it
    @property
    def mean_return(self) -> float:
        # lazy: numpy, which loading suites and the plan never need
        import numpy as np

        return float(np.mean(self.returns))

    @property
    def success_rate(self) -> float | None:
        # lazy: numpy, which loading suites and the plan never need
        import numpy as np

        return None if self.successes is None else float(np.mean(self.successes))


@dataclass(frozen=True)
class TrainRecord:
    """Training progress: means of the update metrics since the previous TrainRecord."""

    step: int
    updates: int
    episodes: int
    metrics: dict[str, float]
    recent_return: float | None
    """Mean return of the training episodes finished since the previous TrainRecord (None if none)."""
    steps_per_s: float
    """Env steps per wall-clock second since the previous TrainRecord."""
    wall_s: float


@dataclass(frozen=True)
class TrackRecord:
    """Training progress for the trackers alone (`--track tensorboard|wandb`), every `--track-every`
    updates: the store keeps `TrainRecord`s at its own pace and never sees these, nor does a checkpoint."""

    step: int
    updates: int
    episodes: int
    metrics: dict[str, float]
    """Means of the update metrics over the updates since the previous TrackRecord."""
    episode_return: float | None
    """Mean return of the last `EPISODE_WINDOW` training episodes (None before the first one ended)."""
    episode_length: float | None
    """Mean length of those episodes."""
    fps: float
    """Env steps per wall-clock second since this attempt of the run started."""
    wall_s: float
    """Seconds since this attempt of the run started."""


@dataclass(frozen=True)
class StepRecord:
    """Where a run is between its records (every few seconds of training, `train(progress_every_s=...)`):
    for progress lines only; the store and the trackers never see it."""

    step: int
    updates: int
    steps_per_s: float
    """Env steps per wall-clock second since the previous StepRecord or TrainRecord."""
    wall_s: float


@dataclass(frozen=True)
class StopPoint:
    """The loop stopped on request (`train(should_stop=...)`) after env step `step` and its updates: the
    state is whole there, so a checkpoint of it resumes as if the run had never stopped. Yielded once per
    job (for its last seed), never at the budget's end."""

    step: int
    wall_s: float
    """Seconds since this call of the loop started."""


@dataclass(frozen=True)
class Note:
    """Something the run's log should say (once per job, for its last seed): how a resumed run went on."""

    message: str


#: How many of the latest training episodes `TrackRecord.episode_return` averages (SB3's ep_info_buffer).
EPISODE_WINDOW = 100

Record = EvalRecord | TrainRecord | TrackRecord | StepRecord | StopPoint | Note


# --- events (worker -> driver) -------------------------------------------------------------------------


@dataclass(frozen=True)
class Started:
    key: str
    node: str
    resumed_from: int
    """Env step of the checkpoint the run continues from (0 for a fresh start)."""
    provenance: dict[str, Any]
    wall_s: float = 0.0
    """Training wall seconds of the run up to `resumed_from`."""
    evaluations: tuple[dict[str, Any], ...] = ()
    """The evaluations the checkpoint carries (`evaluation_fields`), each up to `resumed_from`: the driver
    stores them, so the store covers the step the run resumes from."""
    train_metrics: tuple[tuple[int, dict[str, Any]], ...] = ()
    """The training-metric records the checkpoint carries, (step, `train_fields`)."""


@dataclass(frozen=True)
class Evaluated:
    key: str
    record: EvalRecord
    wall_s: float
    """Training wall seconds of the run so far, across resumes."""


@dataclass(frozen=True)
class Trained:
    key: str
    record: TrainRecord
    wall_s: float


@dataclass(frozen=True)
class Tracked:
    """A `TrackRecord`, for the trackers: the driver stores nothing of it."""

    key: str
    record: TrackRecord
    wall_s: float
    """Training wall seconds of the run so far, across resumes."""


def evaluation_fields(record: EvalRecord, wall_s: float) -> dict[str, Any]:
    """An `EvalRecord` as `Store.add_evaluation`'s keywords, in plain Python types (a checkpoint carries
    them and is loaded with `weights_only=True`)."""
    agents = record.agent_returns
    if agents is not None:
        agents = [[float(r) for r in episode] for episode in agents]
    return {
        "step": int(record.step),
        "updates": int(record.updates),
        "wall_s": float(wall_s),
        "returns": [float(r) for r in record.returns],
        "lengths": [int(n) for n in record.lengths],
        "successes": None if record.successes is None else [bool(x) for x in record.successes],
        "q_bias": None if record.q_bias is None else float(record.q_bias),
        "policy": record.policy,  # a JSON object of plain types, or None
        "agent_returns": agents,
    }


def train_fields(record: TrainRecord) -> dict[str, Any]:
    """A `TrainRecord` as the metrics the store keeps (`Store.add_train_metrics`), in plain Python types."""
    metrics = {name: float(v) for name, v in record.metrics.items()}
    metrics["steps_per_s"] = float(record.steps_per_s)
    metrics["updates"] = int(record.updates)
    if record.recent_return is not None:
        metrics["train_return"] = float(record.recent_return)
    return metrics


@dataclass(frozen=True)
class Stepped:
    """A `StepRecord`: progress between records, for the reporter alone (never stored, never tracked)."""

    key: str
    record: StepRecord
    wall_s: float
    """Training wall seconds of the run so far, across resumes."""


@dataclass(frozen=True)
class Checkpointed:
    key: str
    step: int


@dataclass(frozen=True)
class Log:
    key: str
    message: str


@dataclass(frozen=True)
class Finished:
    key: str
    status: str
    """completed, failed or interrupted."""
    error: str | None = None
    error_step: int | None = None


Event = Started | Evaluated | Trained | Tracked | Stepped | Checkpointed | Log | Finished
