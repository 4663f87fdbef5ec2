"""The worker side of a job (one run, or a group of seeds trained in lockstep): build or resume its state,
relay the loop's records as events, checkpoint at evaluation steps, stop on request, and turn any failure
into `Finished(failed)`. Executors (local process pool, Ray) differ only in where `execute_job` runs; it is
the same function.

A stop request is seen by the loop between env steps (`viac_bench.run.loop.train`'s `should_stop`): the
job checkpoints at the step it stopped at, within a step and its updates of the request, not at its next
record. Every `PROGRESS_EVERY_S` between records the job sends a `Stepped` event, the driver's progress.

Env internals are not snapshotted: a run resumed at an episode boundary resets its training env with seed
`seed + C`, and one resumed in the middle of an episode continues that episode where a replay of it
reproduces the stored one (`viac_bench.run.loop.continue_episodes`). A resumed run's later values equal an
uninterrupted run's where the task's reset does not depend on the seed (and, whatever the task, for a run
stopped in its first episode); the worker logs how the training episode went on.
"""

from __future__ import annotations

import gc
import math
import platform
import traceback
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from viac_bench.contracts import Budget
from viac_bench.contracts.errors import ViacError, machine_limit, one_line
from viac_bench.core import registry
from viac_bench.run import allocator, devices
from viac_bench.run.checkpoint import (
    CHECKPOINT_FORMAT,
    BadCheckpoint,
    History,
    check_checkpoint,
    global_rng_state,
    load_checkpoint,
    remove_temporaries,
    save_checkpoint,
    seed_globals,
    set_aside,
    set_global_rng_state,
)
from viac_bench.run.events import (
    Checkpointed,
    EvalRecord,
    Evaluated,
    Event,
    Finished,
    Log,
    Note,
    Started,
    Stepped,
    StepRecord,
    StopPoint,
    Tracked,
    TrackRecord,
    Trained,
    evaluation_fields,
    train_fields,
)
from viac_bench.run.plan import Job, RunGroup, RunOptions, checkpoint_path, default_checkpoint_every, members
from viac_bench.run.provenance import provenance

#: Bytes a worker holds back while it runs, given back to report a MemoryError (an address space limit can
#: leave too little to build and send even that one line). Far above what the report needs.
MEMORY_RESERVE = 4 << 20

#: Seconds of training between two `Stepped` events (progress between records; none is stored).
PROGRESS_EVERY_S = 5.0

#: A |value| above this in a training metric (e.g. a critic loss) marks the run as diverged.
DIVERGENCE_LIMIT = 1e10


class DivergedError(FloatingPointError):
    """A NaN, an inf or an absurdly large value in a loss or an evaluation."""


def _check_finite(values: dict[str, float], where: str) -> None:
    for name, v in values.items():
        if v is None:
            continue
        if not math.isfinite(v):
            raise DivergedError(f"{name} is {v} ({where})")
        if abs(v) > DIVERGENCE_LIMIT:
            raise DivergedError(f"{name} diverged to {v:.3g} ({where}; limit {DIVERGENCE_LIMIT:.0e})")


def execute_job(
    job: Job,
    options: RunOptions,
    emit: Callable[[Event], None],
    should_stop: Callable[[], bool] = lambda: False,
) -> None:
    """What an executor's worker calls: run (or resume) one job, a run or a group of seeds trained in lockstep
    in this process (`viac_bench.run.loop.train`), each run reported under its own key as if it ran
    alone. A group
    checkpoints as one (under its group key); a failure of one seed (an env exception, a diverged value) fails
    every run of the group, since they share one process and one optimizer step. Never raises for a run's own
    failure: it becomes `Finished(failed)` with the error and the env step."""
    specs = members(job)
    first, seeds = specs[0], [s.seed for s in specs]

    # The loop (torch) is imported inside the run's own error handling: an import that fails (the OS refusing
    # to map libtorch under an address space limit) is that run's failure, said in its one line.
    def start(device: str) -> Any:
        # lazy: the loop (torch) only in the worker, never in the driver
        from viac_bench.run import loop

        if isinstance(job, RunGroup):
            return loop.new_seeds_state(first.task, first.agent, seeds, first.budget, first.her, device)
        return loop.new_state(first.task, first.agent, first.seed, first.budget, first.her, device)

    def records(state: Any) -> Iterator[tuple[int, Any]]:
        # lazy: the loop (torch) only in the worker, never in the driver
        from viac_bench.run import loop

        return loop.train(
            first.task,
            first.agent,
            seeds,
            first.budget,
            train_every=options.train_every,
            state=state,
            env_workers=options.env_workers,
            track_every=options.track_every,
            should_stop=should_stop,
            progress_every_s=PROGRESS_EVERY_S,
        )

    keys = {s.seed: s.key for s in specs}
    _execute(job.key, keys, first.budget, options, emit, start, records)


def _execute(
    ckpt_key: str,
    keys: dict[int, str],
    budget: Budget,
    options: RunOptions,
    emit: Callable[[Event], None],
    start: Callable[[str], Any],
    records: Callable[[Any], Iterator[tuple[int, Any]]],
) -> None:
    """The worker side of one run or one group of seeds (`keys`: seed -> run key): checkpoint, resume,
    relay records as events, stop where the records say (`StopPoint`), turn failures into
    `Finished(failed)` for every run.

    A KeyboardInterrupt raised in the run (by plugin code: an env step, an agent's update) ends it
    interrupted, resumable from its last checkpoint; a MemoryError ends it failed after the run's state is
    dropped, so that reporting it does not run out of memory too."""

    # A refused plugin entry is the driver's to report (once); workers rescan the registry.
    warnings.filterwarnings("ignore", category=registry.PluginClashWarning)
    # Given back before a MemoryError is reported: room to build and send that report.
    reserve = [bytearray(MEMORY_RESERVE)]
    path = checkpoint_path(options.checkpoint_dir, ckpt_key)
    every = options.checkpoint_every or default_checkpoint_every(budget)
    last_seed = list(keys)[-1]
    run_keys = list(keys.values())
    state: Any = None
    step = 0

    def finish(status: str, error: str | None = None, at: int | None = None) -> None:
        for key in run_keys:
            emit(Finished(key, status, error, at))

    try:
        # lazy: torch, imported inside the run's error handling so that an import that fails is the run's
        import torch

        torch.set_num_threads(max(1, options.torch_threads))
        allocator.tune()  # before provenance is taken: Started records what the run trained under
        device = devices.resolve(options.device)
        state, ckpt, history, notes = _resume(path, ckpt_key, run_keys, budget, lambda: start(device))
        if ckpt is None:
            seed_globals(next(iter(keys)))
        wall0 = float(ckpt["wall_s"]) if ckpt is not None else 0.0
        step = state.step
        # Whether (and with how many seeds) the run trained batched: results equal the unbatched run's only up
        # to float reassociation, so a reader of the store can tell.
        prov = {**provenance(options.torch_threads, device), "seeds_batched": len(keys)}
        for key in run_keys:
            carried = tuple(history.evaluations[key]), tuple(history.train[key])
            emit(Started(key, platform.node(), step, prov, wall0, *carried))
            for note in notes:
                emit(Log(key, note))
            if ckpt is not None:
                emit(Log(key, f"resumed from the checkpoint at step {step}"))

        saved = [-1]  # the step of the checkpoint written last by this attempt

        def checkpoint(wall_s: float) -> None:
            payload = {
                "format": CHECKPOINT_FORMAT,
                "key": ckpt_key,
                "step": state.step,
                "wall_s": wall_s,
                "run": state.state_dict(),
                "globals": global_rng_state(),
                **history.payload(),
            }
            save_checkpoint(path, payload)
            saved[0] = state.step
            for key in run_keys:
                emit(Checkpointed(key, state.step))

        wall = wall0
        for seed, record in records(state):
            key = keys[seed]
            if isinstance(record, TrackRecord):  # for the trackers only: not checkpointed
                emit(Tracked(key, record, wall0 + record.wall_s))
                continue
            if isinstance(record, StepRecord):  # progress between records, for the reporter only
                emit(Stepped(key, record, wall0 + record.wall_s))
                continue
            if isinstance(record, Note):
                for k in run_keys:
                    emit(Log(k, record.message))
                continue
            if isinstance(record, StopPoint):  # asked to stop: the state is whole at this step
                step, wall = record.step, wall0 + record.wall_s
                if saved[0] != step:  # not already at this step's evaluation
                    checkpoint(wall)
                finish("interrupted", "stopped by the user", step)
                return
            step = record.step
            wall = wall0 + record.wall_s
            is_eval = isinstance(record, EvalRecord)
            if is_eval:
                where = f"step {step}" + (f", seed {seed}" if len(keys) > 1 else "")
                _check_finite({"evaluation return": record.mean_return, "q_bias": record.q_bias}, where)
                history.evaluations[key].append(evaluation_fields(record, wall))
                emit(Evaluated(key, record, wall))
            else:
                where = f"training, step {step}" + (f", seed {seed}" if len(keys) > 1 else "")
                _check_finite(record.metrics, where)
                history.train[key].append((step, train_fields(record)))
                emit(Trained(key, record, wall))
            # once every seed of a group has its evaluation (the last seed's comes last)
            if is_eval and step < budget.steps and step % every == 0 and seed == last_seed:
                checkpoint(wall)
        if options.keep_checkpoints:
            checkpoint(wall)
        # Otherwise the last checkpoint stays until the driver has stored the end of every run of the job
        # (`viac_bench.run.driver.drive` removes it then): a driver that dies or cannot write before that
        # resumes the job from it next time instead of restarting it from step 0.
        finish("completed")
    except KeyboardInterrupt:
        # Not a fault of the run, and not one to retry: the state may be mid-step, so no checkpoint is written
        # and the next `viac-bench run` resumes from the last one.
        at = state.step if state is not None else step
        finish("interrupted", f"interrupted in its worker (KeyboardInterrupt at step {at})", at)
    except MemoryError as exc:
        at = state.step if state is not None else step
        # What ran out is most likely held by the run's state (its buffer, its envs) or the frames of the
        # traceback: let all of it go before building the report.
        reserve.clear()
        state = None
        _drop_tracebacks(exc)
        gc.collect()
        try:
            line = error_line(exc)
        except MemoryError:
            line = "the machine's limit: out of memory (MemoryError)"
        finish("failed", line, at)
    except Exception as exc:  # noqa: BLE001 - one run's failure never takes the others down
        at = state.step if state is not None else step
        finish("failed", error_line(exc), at)


def _drop_tracebacks(exc: BaseException) -> None:
    """Let go of the frames `exc` and the exceptions it chains hold (and what their locals hold)."""
    seen: set[int] = set()
    current: BaseException | None = exc
    while current is not None and id(current) not in seen:
        seen.add(id(current))
        current.__traceback__ = None
        current = current.__cause__ or current.__context__


def _resume(
    path: Path,
    ckpt_key: str,
    run_keys: Sequence[str],
    budget: Budget,
    fresh: Callable[[], Any],
) -> tuple[Any, dict[str, Any] | None, History, list[str]]:
    """The job's state: loaded from its checkpoint when there is one that passes `check_checkpoint` and
    loads, else fresh (a bad checkpoint is set aside). Returns the state, the checkpoint resumed (or None),
    the records it carries, and one-line notes for the log (temporaries removed, a checkpoint set aside)."""
    removed = remove_temporaries(path)
    notes = [f"removed {t.name}, left by a checkpoint write that never finished" for t in removed]
    state = fresh()
    try:
        ckpt = load_checkpoint(path)
        if ckpt is None:
            return state, None, History.empty(run_keys), notes
        check_checkpoint(ckpt, ckpt_key, run_keys, budget)
        try:
            state.load_state_dict(ckpt["run"])
            set_global_rng_state(ckpt["globals"])
            history = History.of(ckpt, run_keys)
        except Exception as exc:  # noqa: BLE001 - a checkpoint that does not fit this run
            why = f"{type(exc).__name__}: {one_line(str(exc))}"
            raise BadCheckpoint(f"it does not fit this run ({why})") from exc
        if state.step != ckpt["step"]:
            raise BadCheckpoint(f"it says step {ckpt['step']} but its state is at step {state.step}")
        return state, ckpt, history, notes
    except BadCheckpoint as exc:
        aside = set_aside(path)
        notes.append(f"checkpoint {path} set aside as {aside.name}: {exc}; the run restarts from step 0")
        return fresh(), None, History.empty(run_keys), notes


def error_line(exc: BaseException) -> str:
    """A run's failure as the one line the store keeps; the machine's limits said as such. An exception that
    is not one of the project's own errors (a bug, here, in a plugin or in a library) also names the line
    that raised it: the store's line is often all that is left of a failure when someone reads it."""
    limit = machine_limit(exc)
    message = one_line(str(exc))
    text = f"{type(exc).__name__}: {message}" if message else type(exc).__name__
    if limit:
        return f"the machine's limit: {limit} ({text})"
    if isinstance(exc, (ViacError, DivergedError)) or exc.__traceback__ is None:
        return text
    (last,) = traceback.extract_tb(exc.__traceback__, limit=-1)  # the innermost frame alone
    return f"{text} (raised at {Path(last.filename).name}:{last.lineno}, in {last.name})"
