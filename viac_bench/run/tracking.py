"""Experiment tracking: `viac-bench run --track tensorboard|wandb` (repeatable).

The driver, the one process that receives every record from the workers (local or Ray), hands each event
to `Tracking` (`viac_bench.run.driver.drive`): an evaluation right after the store has it, so the tracked
evaluations are the stored ones whatever the executor, and the training metrics of every `--track-every`
updates (`Tracked` events) as they come, which the store never keeps. Each run is one tracked run:

- name `TASK/LABEL/seed-N` (`classic/Pendulum-v1/td3+expectile/seed-0`; LABEL is the agent spec with the
  leaderboard's HER suffix, `td3/her`), and in W&B the group `TASK/LABEL`, so seeds aggregate;
- hyperparameters: the task, suite, seed, run key, budget and the agent's resolved config (every field of
  `viac-bench agent SPEC`), in TensorBoard through its HParams plugin (the HPARAMS dashboard) and in W&B's
  config; the provenance too in W&B's config and TensorBoard's `config` text;
- scalars by env step, under Stable-Baselines3's tags where SB3 logs the same quantity and under `viac/`
  for the rest (the table: docs/tracking.md): at each evaluation `eval/mean_reward`, `eval/mean_ep_length`,
  `eval/success_rate` (tasks with success), `viac/eval/q_bias`, ...; every `--track-every` updates (the
  worker's `Tracked` events, which the store never sees) `train/actor_loss`, `train/critic_loss`,
  `train/n_updates`, `rollout/ep_rew_mean` (the last 100 training episodes), `time/fps`, ... and
  `viac/train/<metric>` for the agent's other update metrics.

Files go under the store's folder: `tensorboard/<name>/` (one event file per attempt; a resumed run purges
what its earlier attempt logged after the checkpoint it resumed from, as the store does) and `wandb/` (W&B's
own layout). W&B runs offline unless `WANDB_MODE` says otherwise (`wandb sync` uploads them later); its
other variables (`WANDB_PROJECT`, default `viac-bench`, `WANDB_ENTITY`) apply. A resumed run continues in a
new W&B run of the same name and group, its config saying the step it resumed from.

A tracker that fails (a full disk, a lost W&B service) is reported once and dropped; the runs and the store
go on.
"""

from __future__ import annotations

import importlib
import json
import os
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, Literal, cast

from viac_bench.contracts.errors import UsageError
from viac_bench.core import agentspec
from viac_bench.learning.her import label_suffix
from viac_bench.run.events import Evaluated, Event, Finished, Started, Tracked
from viac_bench.run.plan import RunSpec

TRACKERS = ("tensorboard", "wandb")
WandbMode = Literal["online", "offline", "disabled", "shared"]
#: What each tracker imports; a missing one is named with the extra that installs it.
_MODULES = {"tensorboard": ("tensorboard", "torch.utils.tensorboard"), "wandb": ("wandb",)}


def check(names: Iterable[str] | None) -> list[str]:
    """The trackers asked for, once each, each importable: else one line naming the extra to install."""
    out: list[str] = []
    for name in names or ():
        if name not in TRACKERS:
            raise UsageError(f"unknown tracker {name!r}; valid: {', '.join(TRACKERS)}")
        if name in out:
            continue
        install = f"pip install 'viac-bench[{name}]'"
        for module in _MODULES[name]:
            try:
                importlib.import_module(module)
            except ModuleNotFoundError as exc:
                raise UsageError(
                    f"--track {name} needs {exc.name}, which is not installed: {install}"
                ) from None
            except ImportError as exc:
                why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                raise UsageError(f"--track {name}: importing {module} failed ({why}); {install}") from None
        out.append(name)
    return out


def agent_label(spec: RunSpec) -> str:
    """The agent as the leaderboard labels its rows: the spec, with `/her...` when the run relabels."""

    return spec.agent + label_suffix(spec.her)


def run_name(spec: RunSpec) -> str:
    return f"{spec.task.id}/{agent_label(spec)}/seed-{spec.seed}"


def group_name(spec: RunSpec) -> str:
    return f"{spec.task.id}/{agent_label(spec)}"


def hyperparameters(spec: RunSpec) -> dict[str, Any]:
    """What determines the run, nested: task, seed, budget and the agent's every resolved field."""

    return {
        "task": spec.task.id,
        "task_version": spec.task.version,
        "suite": spec.suite,
        "agent": spec.agent,
        "label": agent_label(spec),
        "seed": spec.seed,
        "key": spec.key,
        "her": spec.her or "none",
        "budget": spec.budget_json(),
        "config": agentspec.parse(spec.agent).resolved(),
    }


def flatten(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """`{"budget": {"steps": 10}}` -> `{"budget.steps": 10}`; lists and None as their JSON text."""
    out: dict[str, Any] = {}
    for k, v in tree.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, name + "."))
        elif isinstance(v, bool | int | float | str):
            out[name] = v
        else:
            out[name] = json.dumps(v)
    return out


#: Update metrics under the tag Stable-Baselines3 logs them by (its TD3 and SAC); any other update metric
#: goes under `viac/train/` (`docs/tracking.md` lists them).
SB3_TRAIN = {
    "actor_loss": "train/actor_loss",
    "critic_loss": "train/critic_loss",
    "alpha": "train/ent_coef",
    "alpha_loss": "train/ent_coef_loss",
}


def scalars(event: Tracked | Evaluated) -> dict[str, float]:
    """The scalars an event carries, by tag: SB3's where SB3 logs the same quantity, `viac/...` for the rest
    (the mapping: `docs/tracking.md`)."""
    if isinstance(event, Evaluated):
        e = event.record
        out = {
            "eval/mean_reward": e.mean_return,
            "eval/mean_ep_length": sum(e.lengths) / len(e.lengths),
            "viac/eval/q_bias": e.q_bias,
            "viac/eval/updates": float(e.updates),
            "viac/eval/wall_s": event.wall_s,
        }
        if e.success_rate is not None:
            out["eval/success_rate"] = e.success_rate
        return out
    r = event.record
    out = {SB3_TRAIN.get(k, f"viac/train/{k}"): float(v) for k, v in r.metrics.items()}
    out.update(
        {
            "train/n_updates": float(r.updates),
            "time/fps": r.fps,
            "time/episodes": float(r.episodes),
            "time/time_elapsed": event.wall_s,
            "time/total_timesteps": float(r.step),
        }
    )
    if r.episode_return is not None and r.episode_length is not None:
        out["rollout/ep_rew_mean"] = r.episode_return
        out["rollout/ep_len_mean"] = r.episode_length
    return out


class TensorBoard:
    """One `torch.utils.tensorboard.SummaryWriter` per active run, under `folder/tensorboard/<name>/`."""

    name = "tensorboard"

    def __init__(self, folder: Path) -> None:
        self.folder = folder / "tensorboard"
        self.writers: dict[str, Any] = {}

    def start(self, spec: RunSpec, started: Started) -> None:
        # lazy: torch, which the driver and the commands that never train do not import
        from torch.utils.tensorboard import SummaryWriter
        from torch.utils.tensorboard.summary import hparams

        self.finish(spec, "restarted")
        # An event of step >= purge_step that an earlier attempt wrote is dropped by TensorBoard's readers:
        # the store keeps what a resumed run had up to its checkpoint, and so does the board.
        purge = started.resumed_from + 1 if started.resumed_from else 0
        writer = SummaryWriter(log_dir=str(self.folder / run_name(spec)), purge_step=purge)
        config = hyperparameters(spec)
        metrics = ["eval/mean_reward", "viac/eval/q_bias"]
        metrics += ["eval/success_rate"] if spec.task.success_key else []
        # hparams() written into this run's own folder (SummaryWriter.add_hparams would open a second one).
        for summary in hparams(flatten(config), {m: 0.0 for m in metrics}):
            writer.file_writer.add_summary(summary)  # type: ignore[attr-defined]  # made by __init__
        text = json.dumps({**config, "provenance": started.provenance}, indent=2, default=str)
        writer.add_text("config", "```json\n" + text + "\n```", global_step=started.resumed_from)
        self.writers[spec.key] = writer

    def log(self, spec: RunSpec, step: int, values: dict[str, float]) -> None:
        writer = self.writers.get(spec.key)
        if writer is not None:
            for tag, value in values.items():
                writer.add_scalar(tag, value, global_step=step)

    def finish(self, spec: RunSpec, status: str) -> None:
        writer = self.writers.pop(spec.key, None)
        if writer is not None:
            writer.close()

    def close(self) -> str:
        for writer in self.writers.values():
            writer.close()
        self.writers.clear()
        return f"tensorboard: event files in {self.folder} (view: tensorboard --logdir {self.folder})"


class WandB:
    """One W&B run per active run (several at once in the driver), written under `folder/wandb/`."""

    name = "wandb"

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.runs: dict[str, Any] = {}
        # wandb itself refuses a mode it does not know, naming the valid ones.
        self.mode = cast(WandbMode, os.environ.get("WANDB_MODE", "offline"))

    def start(self, spec: RunSpec, started: Started) -> None:
        # lazy: wandb, an optional tracker's package
        import wandb

        self.finish(spec, "restarted")
        self.folder.mkdir(parents=True, exist_ok=True)
        config = {**hyperparameters(spec), "provenance": started.provenance}
        config["resumed_from"] = started.resumed_from
        self.runs[spec.key] = wandb.init(
            project=os.environ.get("WANDB_PROJECT", "viac-bench"),
            dir=str(self.folder),
            name=run_name(spec),
            group=group_name(spec),
            job_type=spec.suite,
            tags=[spec.suite, spec.task.id],
            config=config,
            mode=self.mode,
            reinit="create_new",  # the driver holds every active run at once
            # The driver's own output stays the driver's (no console capture, no banner per run).
            settings=wandb.Settings(console="off", silent=True),
        )

    def log(self, spec: RunSpec, step: int, values: dict[str, float]) -> None:
        run = self.runs.get(spec.key)
        if run is not None:
            run.log(values, step=step)

    def finish(self, spec: RunSpec, status: str) -> None:
        run = self.runs.pop(spec.key, None)
        if run is not None:
            run.summary["status"] = status
            run.finish(exit_code=0 if status == "completed" else 1)

    def close(self) -> str:
        for key in list(self.runs):
            self.runs.pop(key).finish(exit_code=1)
        where = self.folder / "wandb"
        if self.mode == "offline":
            return f"wandb: offline runs in {where} (upload: wandb sync {where}/offline-run-*)"
        return f"wandb: runs logged ({self.mode}), local files in {where}"


class Tracking:
    """The trackers of one `viac-bench run`, fed every event by the driver (`runner.drive`)."""

    def __init__(self, names: Iterable[str], folder: Path, warn: Callable[[str], None]) -> None:
        kinds = {"tensorboard": TensorBoard, "wandb": WandB}
        self.backends: list[Any] = [kinds[n](Path(folder)) for n in names]
        self.warn = warn

    def event(self, spec: RunSpec, event: Event) -> None:
        for backend in list(self.backends):
            try:
                if isinstance(event, Started):
                    backend.start(spec, event)
                elif isinstance(event, Tracked | Evaluated):
                    backend.log(spec, event.record.step, scalars(event))
                elif isinstance(event, Finished):
                    backend.finish(spec, event.status)
            except Exception as exc:  # noqa: BLE001 - a tracker never takes the runs or the store down
                self.backends.remove(backend)
                self.warn(
                    f"--track {backend.name} stopped ({type(exc).__name__}: {exc}); "
                    "the store has every result"
                )

    def close(self) -> None:
        for backend in self.backends:
            try:
                self.warn(backend.close())
            except Exception as exc:  # noqa: BLE001
                self.warn(f"--track {backend.name}: closing failed ({type(exc).__name__}: {exc})")
        self.backends = []
