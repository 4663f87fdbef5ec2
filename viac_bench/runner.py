"""The runner: a grid of RunSpecs, the worker side of one run (checkpoints, resume, failure isolation), and
the driver that alone writes the store.

    specs = grid(suite, tasks, agents, seeds, budget_for)      # plain product, each with a stable key
    summary = drive(specs, store, LocalExecutor(workers=2), options)

Data flows one way: specs go down to workers, `Event`s come back up; only the driver writes the store.
Executors (local process pool, Ray) differ only in where `execute_run` runs; it is the same function.

Resume: a worker checkpoints the whole run state (agent, optimizers, replay buffer, counters, RNGs) at
evaluation steps, atomically. A run that starts from a checkpoint at step C reports it
(`Started.resumed_from`) and the driver drops what the store holds after C before anything new arrives,
so evaluations are replaced, never duplicated, and those up to C are kept. The training env restarts a
fresh episode on resume (env internals are not snapshotted); the worker logs that it did.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import platform
import random
import signal
import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from viac_bench import allocator, devices
from viac_bench.api import Budget, TaskSpec

CHECKPOINT_FORMAT = 1

#: A |value| above this in a training metric (e.g. a critic loss) marks the run as diverged.
DIVERGENCE_LIMIT = 1e10


# --- the plan ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunSpec:
    """One run: a task, an agent (canonical spec and its resolved config), a seed and a budget."""

    suite: str
    task: TaskSpec
    agent: str
    config: dict[str, Any]
    """The agent's resolved config, plus ``"her"`` (the canonical HER spec) when the run relabels: so HER is
    part of the run key and of the stored config, and a run without HER keeps the key it always had."""
    seed: int
    budget: Budget

    @property
    def her(self) -> str | None:
        """The run's hindsight-relabeling spec (canonical), None when off."""
        return self.config.get("her")

    @property
    def key(self) -> str:
        """Stable across processes and sessions: a hash of everything that determines the run's results."""
        return run_key(self.task, self.agent, self.config, self.seed, self.budget)

    @property
    def label(self) -> str:
        from viac_bench.her import label_suffix

        return f"{self.task.id} {self.agent}{label_suffix(self.her)} seed {self.seed}"

    def budget_json(self) -> dict[str, Any]:
        return _budget_fields(self.budget)


def _budget_fields(budget: Budget) -> dict[str, Any]:
    out = dataclasses.asdict(budget)
    out.pop("seeds")  # how many seeds a preset runs is not part of one run
    return out


def run_key(task: TaskSpec, agent: str, config: dict[str, Any], seed: int, budget: Budget) -> str:
    payload = {
        "task": task.id,
        "upstream": task.upstream_id,
        "agent": agent,
        "config": config,
        "seed": seed,
        "budget": _budget_fields(budget),
    }
    blob = json.dumps(payload, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def grid(
    suite: str,
    tasks: Sequence[TaskSpec],
    agents: Sequence[Any],
    seeds: Sequence[int],
    budget_for: Callable[[TaskSpec], Budget],
    her_for: Callable[[TaskSpec], str | None] | None = None,
) -> list[RunSpec]:
    """The plain product task x agent x seed. `agents` are parsed specs (`viac_bench.agentspec.AgentSpec`);
    `her_for(task)` is the task's canonical HER spec (None, or no `her_for`: off)."""

    def config(agent: Any, task: TaskSpec) -> dict[str, Any]:
        her = her_for(task) if her_for is not None else None
        return agent.identity() if her is None else {**agent.identity(), "her": her}

    return [
        RunSpec(suite, task, agent.canonical, config(agent, task), seed, budget_for(task))
        for task in tasks
        for agent in agents
        for seed in seeds
    ]


@dataclass(frozen=True)
class RunGroup:
    """Runs that differ only by seed, trained together in one process (`viac-bench run --vectorize-seeds`).
    Each member stays an ordinary run in the store, under its own key."""

    specs: tuple[RunSpec, ...]

    @property
    def key(self) -> str:
        """The group's checkpoint name: stable for the same member runs."""
        blob = ",".join(s.key for s in self.specs)
        return "seeds-" + hashlib.sha256(blob.encode()).hexdigest()[:16]

    @property
    def label(self) -> str:
        first = self.specs[0]
        return f"{first.task.id} {first.agent} seeds {','.join(str(s.seed) for s in self.specs)}"


Job = RunSpec | RunGroup
"""What an executor schedules: one run, or a group of seeds that runs in one worker."""


def members(job: Job) -> tuple[RunSpec, ...]:
    return job.specs if isinstance(job, RunGroup) else (job,)


def seed_bucket(spec: RunSpec) -> str:
    """What runs must share to train as one group of seeds: task, agent, config and budget."""
    return json.dumps(
        [spec.task.id, spec.agent, spec.config, _budget_fields(spec.budget)], sort_keys=True, default=str
    )


def group_seeds(specs: Sequence[RunSpec], size: int, checkpoint_dir: Path) -> list[Job]:
    """The runs to do as jobs: runs that share task, agent, config and budget go in groups of up to `size`
    seeds (in plan order); a run with a checkpoint of its own resumes alone, and so does a lone seed or a
    run whose algorithm cannot hold a seed axis."""
    if size <= 1:
        return list(specs)
    from viac_bench import agentspec

    can_batch: dict[str, bool] = {}
    buckets: dict[str, list[RunSpec]] = {}
    jobs: list[Job | list[RunSpec]] = []
    for s in specs:
        if s.agent not in can_batch:
            can_batch[s.agent] = agentspec.parse(s.agent).supports_seed_axis
        if not can_batch[s.agent] or checkpoint_path(checkpoint_dir, s.key).exists():
            jobs.append(s)
            continue
        shape = seed_bucket(s)
        bucket = buckets.get(shape)
        if bucket is None or len(bucket) == size:
            bucket = buckets[shape] = []
            jobs.append(bucket)
        bucket.append(s)
    out: list[Job] = []
    for j in jobs:
        if isinstance(j, list):
            out.append(j[0] if len(j) == 1 else RunGroup(tuple(j)))
        else:
            out.append(j)
    return out


# --- events (worker -> driver) -------------------------------------------------------------------------


@dataclass(frozen=True)
class Started:
    key: str
    node: str
    resumed_from: int
    """Env step of the checkpoint the run continues from (0 for a fresh start)."""
    provenance: dict[str, Any]


@dataclass(frozen=True)
class Evaluated:
    key: str
    record: Any  # viac_bench.loop.EvalRecord
    wall_s: float
    """Training wall seconds of the run so far, across resumes."""


@dataclass(frozen=True)
class Trained:
    key: str
    record: Any  # viac_bench.loop.TrainRecord
    wall_s: float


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


Event = Started | Evaluated | Trained | Checkpointed | Log | Finished


@dataclass(frozen=True)
class RunOptions:
    """How runs execute (not part of a run's identity: changing these never changes a run key)."""

    checkpoint_dir: Path
    checkpoint_every: int | None = None
    """Env steps between checkpoints (at evaluation steps); None: `default_checkpoint_every`."""
    torch_threads: int = 1
    train_every: int = 1_000
    """Env steps between training-metric records (and progress reports)."""
    keep_checkpoints: bool = False
    """Keep a completed run's last checkpoint (it holds the replay buffer: often large)."""
    device: str | None = None
    """Torch device runs train on (`viac_bench.devices`): None or `auto` picks CUDA when the worker sees a GPU
    (resolved in each worker, so a Ray cluster's GPU nodes use theirs), else the CPU."""
    vectorize_seeds: int = 1
    """Seeds of one (task, agent) trained together in one process (`group_seeds`); 1: each run alone."""


def default_checkpoint_every(budget: Budget) -> int:
    """Every evaluation, or every k-th one so that a run writes at most about 20 checkpoints."""
    evals = max(1, math.ceil(budget.steps / budget.eval_every))
    return budget.eval_every * max(1, math.ceil(evals / 20))


def checkpoint_path(checkpoint_dir: Path, key: str) -> Path:
    return Path(checkpoint_dir) / f"{key}.pt"


# --- checkpoints -----------------------------------------------------------------------------------------


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """Write atomically: a temporary file in the same folder, fsync, rename, fsync the folder."""
    import torch

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        torch.save(payload, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def load_checkpoint(path: Path) -> dict[str, Any] | None:
    """The checkpoint at `path`, loaded safely (`weights_only=True`), or None if there is none."""
    import torch

    if not path.exists():
        return None
    payload = torch.load(path, map_location="cpu", weights_only=True)
    if payload.get("format") != CHECKPOINT_FORMAT:
        raise RuntimeError(
            f"checkpoint {path} has format {payload.get('format')}, expected {CHECKPOINT_FORMAT}"
        )
    return payload


def _global_rng_state() -> dict[str, Any]:
    import numpy as np
    import torch

    py = random.getstate()
    np_state = np.random.get_state()
    return {
        "python": [py[0], list(py[1]), py[2]],
        "numpy": [np_state[0], torch.from_numpy(np_state[1].copy()), *np_state[2:]],
        "torch": torch.get_rng_state(),
    }


def _set_global_rng_state(state: dict[str, Any]) -> None:
    import numpy as np
    import torch

    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    name, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((name, keys.numpy(), pos, has_gauss, cached))
    torch.set_rng_state(state["torch"])


def _seed_globals(seed: int) -> None:
    import numpy as np
    import torch

    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


# --- the worker side of one run ---------------------------------------------------------------------------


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


def execute_run(
    spec: RunSpec,
    options: RunOptions,
    emit: Callable[[Event], None],
    should_stop: Callable[[], bool] = lambda: False,
) -> None:
    """Run (or resume) one run, reporting through `emit`. Never raises for a run's own failure: an env
    exception, a NaN/inf or a diverged value becomes `Finished(failed)` with the error and the env step."""
    from viac_bench import loop

    def start(device: str) -> Any:
        return loop.new_state(spec.task, spec.agent, spec.seed, spec.budget, spec.her, device)

    def records(state: Any) -> Iterator[tuple[int, Any]]:
        run = loop.run_one(
            spec.task, spec.agent, spec.seed, spec.budget, train_every=options.train_every, state=state
        )
        return ((spec.seed, r) for r in run)

    _execute(spec.key, {spec.seed: spec.key}, spec.budget, options, emit, should_stop, start, records)


def execute_group(
    group: RunGroup,
    options: RunOptions,
    emit: Callable[[Event], None],
    should_stop: Callable[[], bool] = lambda: False,
) -> None:
    """Run (or resume) the runs of `group` in lockstep in this process (`viac_bench.loop.run_seeds`), each
    reported under its own run key as if it ran alone. The group checkpoints as one (under its group key);
    a failure of one seed (an env exception, a diverged value) fails every run of the group, since they
    share one process and one optimizer step."""
    from viac_bench import loop

    first = group.specs[0]
    seeds = [s.seed for s in group.specs]

    def start(device: str) -> Any:
        return loop.new_seeds_state(first.task, first.agent, seeds, first.budget, first.her, device)

    def records(state: Any) -> Iterator[tuple[int, Any]]:
        return loop.run_seeds(
            first.task, first.agent, seeds, first.budget, train_every=options.train_every, state=state
        )

    keys = {s.seed: s.key for s in group.specs}
    _execute(group.key, keys, first.budget, options, emit, should_stop, start, records)


def execute_job(
    job: Job,
    options: RunOptions,
    emit: Callable[[Event], None],
    should_stop: Callable[[], bool] = lambda: False,
) -> None:
    """What an executor's worker calls: `execute_run` for a RunSpec, `execute_group` for a RunGroup."""
    if isinstance(job, RunGroup):
        execute_group(job, options, emit, should_stop)
    else:
        execute_run(job, options, emit, should_stop)


def _execute(
    ckpt_key: str,
    keys: dict[int, str],
    budget: Budget,
    options: RunOptions,
    emit: Callable[[Event], None],
    should_stop: Callable[[], bool],
    start: Callable[[str], Any],
    records: Callable[[Any], Iterator[tuple[int, Any]]],
) -> None:
    """The worker side of one run or one group of seeds (`keys`: seed -> run key): checkpoint, resume,
    relay records as events, stop on request, turn failures into `Finished(failed)` for every run."""
    import warnings

    import torch

    from viac_bench import loop, registry
    from viac_bench.provenance import provenance

    # A refused plugin entry is the driver's to report (once); workers rescan the registry.
    warnings.filterwarnings("ignore", category=registry.PluginClashWarning)
    torch.set_num_threads(max(1, options.torch_threads))
    allocator.tune()  # before provenance is taken: Started records what the run trained under
    path = checkpoint_path(options.checkpoint_dir, ckpt_key)
    every = options.checkpoint_every or default_checkpoint_every(budget)
    last_seed = list(keys)[-1]
    state = None
    step = 0

    def finish(status: str, error: str | None = None, at: int | None = None) -> None:
        for key in keys.values():
            emit(Finished(key, status, error, at))

    try:
        device = devices.resolve(options.device)
        state = start(device)
        ckpt = load_checkpoint(path)
        wall0 = 0.0
        if ckpt is not None:
            state.load_state_dict(ckpt["run"])
            _set_global_rng_state(ckpt["globals"])
            wall0 = float(ckpt["wall_s"])
        else:
            _seed_globals(next(iter(keys)))
        step = state.step
        # Whether (and with how many seeds) the run trained batched: results equal the unbatched run's only up
        # to float reassociation, so a reader of the store can tell.
        prov = {**provenance(options.torch_threads, device), "seeds_batched": len(keys)}
        for key in keys.values():
            emit(Started(key, platform.node(), step, prov))
            if ckpt is not None:
                msg = f"resumed from the checkpoint at step {step}; the training env starts a fresh episode"
                emit(Log(key, msg))

        def checkpoint(wall_s: float) -> None:
            payload = {
                "format": CHECKPOINT_FORMAT,
                "key": ckpt_key,
                "step": state.step,
                "wall_s": wall_s,
                "run": state.state_dict(),
                "globals": _global_rng_state(),
            }
            save_checkpoint(path, payload)
            for key in keys.values():
                emit(Checkpointed(key, state.step))

        wall = wall0
        for seed, record in records(state):
            key = keys[seed]
            step = record.step
            wall = wall0 + record.wall_s
            is_eval = isinstance(record, loop.EvalRecord)
            if is_eval:
                where = f"step {step}" + (f", seed {seed}" if len(keys) > 1 else "")
                _check_finite({"evaluation return": record.mean_return, "q_bias": record.q_bias}, where)
                emit(Evaluated(key, record, wall))
            else:
                where = f"training, step {step}" + (f", seed {seed}" if len(keys) > 1 else "")
                _check_finite(record.metrics, where)
                emit(Trained(key, record, wall))
            if step >= budget.steps or seed != last_seed:  # a group decides once all its seeds reported
                continue
            # At an evaluation step the training record comes first: stopping waits for the evaluation,
            # so a resumed run never skips it.
            stop = should_stop() and (is_eval or step % budget.eval_every != 0)
            if stop or (is_eval and step % every == 0):
                checkpoint(wall)
            if stop:
                finish("interrupted", "stopped by the user", step)
                return
        if options.keep_checkpoints:
            checkpoint(wall)
        else:
            path.unlink(missing_ok=True)
        finish("completed")
    except Exception as exc:  # noqa: BLE001 - one run's failure never takes the others down
        at = state.step if state is not None else step
        finish("failed", f"{type(exc).__name__}: {exc}", at)


# --- executors ------------------------------------------------------------------------------------------


class Executor(Protocol):
    """Runs jobs (RunSpecs, or RunGroups of seeds) somewhere and streams their events back to the driver, in
    any order across runs and in order within a run. Every run handed to `run` (each member of a group)
    ends with exactly one `Finished` event."""

    def run(self, jobs: Sequence[Job], options: RunOptions) -> Iterator[Event]: ...

    def cancel(self) -> None:
        """Ask every active run to checkpoint and stop (Ctrl-C); `run` keeps yielding until they have."""
        ...


# --- the driver -------------------------------------------------------------------------------------------


@dataclass
class Summary:
    completed: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    interrupted: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    stop_requested: bool = False
    nodes: dict[str, str] = field(default_factory=dict)
    """Run key -> the node that ran it (its last attempt)."""

    @property
    def ok(self) -> bool:
        return not self.failed and not self.interrupted


class Reporter(Protocol):
    """Shows progress (rich bars on a terminal, plain lines in logs); never writes the store."""

    def event(self, spec: RunSpec, event: Event) -> None: ...

    def message(self, text: str) -> None: ...


class Tracker(Protocol):
    """Sees every event after the store has it (`viac_bench.tracking`: TensorBoard, W&B); never writes the
    store."""

    def event(self, spec: RunSpec, event: Event) -> None: ...


def drive(
    specs: Sequence[RunSpec],
    store: Any,
    executor: Executor,
    options: RunOptions,
    *,
    force: bool = False,
    reporter: Reporter | None = None,
    tracker: Tracker | None = None,
) -> Summary:
    """Record the plan, run what is not complete (everything with `force`), and store what comes back (then
    show it to the reporter and the tracker)."""
    summary = Summary()
    by_key = {s.key: s for s in specs}
    for s in specs:
        store.upsert_run(
            key=s.key,
            suite=s.suite,
            task_id=s.task.id,
            task_version=s.task.version,
            agent=s.agent,
            config=s.config,
            seed=s.seed,
            budget=s.budget_json(),
        )
    todo = []
    for s in specs:
        row = store.run(s.key)
        if row is not None and row.status == "completed" and not force:
            summary.skipped.append(s.key)
            continue
        if force:
            store.reset_run(s.key)
            checkpoint_path(options.checkpoint_dir, s.key).unlink(missing_ok=True)
        todo.append(s)

    pending = {s.key for s in todo}
    jobs = group_seeds(todo, options.vectorize_seeds, options.checkpoint_dir)
    if force:  # a group's checkpoint, like a run's, is not resumed by a rerun
        for job in jobs:
            checkpoint_path(options.checkpoint_dir, job.key).unlink(missing_ok=True)

    def on_sigint(signum: int, frame: Any) -> None:
        if summary.stop_requested:  # a second Ctrl-C: abort now
            raise KeyboardInterrupt
        summary.stop_requested = True
        executor.cancel()
        if reporter is not None:
            reporter.message("stopping: active runs checkpoint and stop (Ctrl-C again to abort)")

    in_main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, on_sigint) if in_main else None
    try:
        for event in executor.run(jobs, options):
            _record(store, by_key[event.key], event, summary)
            if isinstance(event, Finished):
                pending.discard(event.key)
            if reporter is not None:
                reporter.event(by_key[event.key], event)
            if tracker is not None:
                tracker.event(by_key[event.key], event)
    finally:
        if in_main:
            signal.signal(signal.SIGINT, previous)
        for key in pending:  # never started, or lost without a word: resumable next time
            store.finish_run(key, "interrupted", error="the driver stopped before the run finished")
            summary.interrupted.append(key)
    return summary


def _record(store: Any, spec: RunSpec, event: Event, summary: Summary) -> None:
    key = spec.key
    if isinstance(event, Started):
        store.truncate_after(key, event.resumed_from)
        store.mark_running(key, node=event.node, provenance=event.provenance)
        summary.nodes[key] = event.node
    elif isinstance(event, Evaluated):
        r = event.record
        store.add_evaluation(
            key,
            step=r.step,
            updates=r.updates,
            wall_s=event.wall_s,
            returns=r.returns,
            lengths=r.lengths,
            successes=r.successes,
            q_bias=r.q_bias,
        )
        store.set_progress(key, r.step, event.wall_s)
    elif isinstance(event, Trained):
        r = event.record
        metrics = dict(r.metrics)
        metrics["steps_per_s"] = r.steps_per_s
        metrics["updates"] = r.updates
        if r.recent_return is not None:
            metrics["train_return"] = r.recent_return
        store.add_train_metrics(key, r.step, metrics)
        store.set_progress(key, r.step, event.wall_s)
    elif isinstance(event, Finished):
        store.finish_run(key, event.status, error=event.error, error_step=event.error_step)
        if event.status == "completed":
            summary.completed.append(key)
        elif event.status == "failed":
            summary.failed[key] = f"step {event.error_step}: {event.error}"
        else:
            summary.interrupted.append(key)
