"""The runner: a grid of RunSpecs, the worker side of one run (checkpoints, resume, failure isolation), and
the driver that alone writes the store.

    specs = grid(suite, tasks, agents, seeds, budget_for)      # plain product, each with a stable key
    summary = drive(specs, store, LocalExecutor(workers=2), options)

Data flows one way: specs go down to workers, `Event`s come back up; only the driver writes the store.
Executors (local process pool, Ray) differ only in where `execute_job` runs; it is the same function.

Resume, and why nothing is lost. A worker checkpoints the whole run state (agent, optimizers, replay buffer,
counters, RNGs) at evaluation steps, atomically, and the checkpoint *carries the run's records*: every
evaluation (and training-metric record) the run emitted up to its step. The worker cannot know whether the
driver has stored those (the driver may lag and then be killed, its store may be locked or full, its WAL
lost), so the checkpoint never relies on it: a run that starts from a checkpoint at step C reports it with
the records it carries (`Started`), and the driver, in one transaction, drops what the store holds after C
and stores those records. So a run resumes only from a step its store then covers, evaluations are replaced,
never duplicated, and none is skipped. The records are small (a few numbers per evaluation) beside the
replay buffer the checkpoint already holds; no acknowledgement has to travel back to the worker, so the rule
holds alike on local processes and Ray.

A checkpoint is checked before it is resumed (`check_checkpoint`): its run key, its step against the budget,
and that its records are every evaluation up to its step. One that cannot be loaded or fails a check is set
aside (`<name>.bad`, kept for inspection), logged in one line, and the run restarts from step 0 (its stored
evaluations are then replaced); a run keeps one checkpoint, replaced atomically, so there is no older one to
fall back to. Checkpoints of an earlier viac-bench (format 1) carry no records: one is resumed only when the
store already holds every evaluation up to its step (`RunOptions.store_covers`, looked up by the driver).

The driver marks a run completed only when the store holds every evaluation step of its budget
(`viac_bench.store.evaluation_steps`); a run that reports completion with one missing is failed, and
`viac-bench status` flags any run marked completed that lacks one (a store written before this rule).

The training env restarts a fresh episode on resume (env internals are not snapshotted): the resumed run's
training env is reset with seed `seed + C`, so a resumed run's later values equal an uninterrupted run's
only where the task's reset does not depend on the seed at that point; the worker logs that it did.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import os
import platform
import random
import signal
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, cast

from viac_bench import allocator, devices
from viac_bench.api import Budget, TaskSpec
from viac_bench.errors import FaultError, machine_limit, one_line
from viac_bench.store import evaluation_row, evaluation_steps, metrics_row

#: 2: the checkpoint carries the run's records (`history`). 1 (read, never written): it did not.
CHECKPOINT_FORMAT = 2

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
        """Stable across processes and invocations: a hash of everything that determines the run's results."""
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
    record: Any  # viac_bench.loop.EvalRecord
    wall_s: float
    """Training wall seconds of the run so far, across resumes."""


@dataclass(frozen=True)
class Trained:
    key: str
    record: Any  # viac_bench.loop.TrainRecord
    wall_s: float


def evaluation_fields(record: Any, wall_s: float) -> dict[str, Any]:
    """An `EvalRecord` as `Store.add_evaluation`'s keywords, in plain Python types (a checkpoint carries
    them and is loaded with `weights_only=True`)."""
    return {
        "step": int(record.step),
        "updates": int(record.updates),
        "wall_s": float(wall_s),
        "returns": [float(r) for r in record.returns],
        "lengths": [int(n) for n in record.lengths],
        "successes": None if record.successes is None else [bool(x) for x in record.successes],
        "q_bias": None if record.q_bias is None else float(record.q_bias),
        "policy": getattr(record, "policy", None),  # a JSON object of plain types, or None
    }


def train_fields(record: Any) -> dict[str, Any]:
    """A `TrainRecord` as the metrics the store keeps (`Store.add_train_metrics`), in plain Python types."""
    metrics = {name: float(v) for name, v in record.metrics.items()}
    metrics["steps_per_s"] = float(record.steps_per_s)
    metrics["updates"] = int(record.updates)
    if record.recent_return is not None:
        metrics["train_return"] = float(record.recent_return)
    return metrics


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
    env_workers: int = 0
    """Step a job's envs in worker processes, one per env, at most this many at once
    (`viac_bench.vector_envs.make_envs`); 0: in the job's own process. The records are the same either way."""
    store_covers: Mapping[str, int] = field(default_factory=dict)
    """Per run key, the env step up to which the store held every evaluation when the driver started
    (`Store.coverage`): what a checkpoint that does not carry its records (format 1) is checked against."""


def default_checkpoint_every(budget: Budget) -> int:
    """Every evaluation, or every k-th one so that a run writes at most about 20 checkpoints."""
    evals = max(1, math.ceil(budget.steps / budget.eval_every))
    return budget.eval_every * max(1, math.ceil(evals / 20))


def checkpoint_path(checkpoint_dir: Path, key: str) -> Path:
    return Path(checkpoint_dir) / f"{key}.pt"


# --- checkpoints -----------------------------------------------------------------------------------------


class BadCheckpoint(Exception):
    """A checkpoint that cannot be resumed; the message is the reason, one line."""


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """Write atomically: a temporary file in the same folder, fsync, rename, fsync the folder. A write that
    fails (a full disk) removes its temporary file and leaves the previous checkpoint as it was."""
    import torch

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            out = _KeepWriteError(f)
            try:
                torch.save(payload, out)  # type: ignore[arg-type]  # a file-like object with write()
            except RuntimeError as exc:  # torch's zip writer says "unexpected pos" for a full disk
                if out.error is not None:
                    raise out.error from exc
                raise
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class _KeepWriteError:
    """The file `torch.save` writes through, keeping the `OSError` of a write that failed (ENOSPC: a full
    disk), which torch's own error does not name."""

    def __init__(self, f: Any) -> None:
        self.f = f
        self.error: OSError | None = None

    def write(self, data: Any) -> int:
        try:
            return self.f.write(data)
        except OSError as exc:
            self.error = exc
            raise

    def flush(self) -> None:
        self.f.flush()


def remove_temporaries(path: Path) -> list[Path]:
    """Delete the temporary files a killed or failed `save_checkpoint` of `path` left behind (only this
    checkpoint's: a job is the only writer of its own checkpoint)."""
    gone = sorted(path.parent.glob(f".{path.name}.*.tmp")) if path.parent.is_dir() else []
    for tmp in gone:
        tmp.unlink(missing_ok=True)
    return gone


def load_checkpoint(path: Path) -> dict[str, Any] | None:
    """The checkpoint at `path`, loaded safely (`weights_only=True`: nothing in it is ever executed), or None
    if there is none. `BadCheckpoint` (one line) when it cannot be loaded."""
    import torch

    if not path.exists():
        return None
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - truncated, empty, garbage, unsafe: all one answer
        raise BadCheckpoint(_load_failure(exc)) from exc
    if not isinstance(payload, dict):
        raise BadCheckpoint(f"it holds a {type(payload).__name__}, not a checkpoint")
    return payload


def _load_failure(exc: BaseException) -> str:
    """Why `torch.load` failed, in one plain line: without torch's advice to load with `weights_only=False`
    (never done here) or its ANSI codes."""
    text = str(exc)
    if "Weights only load failed" in text:
        advice = (
            "weights_only",
            "Weights only load failed",
            "Check the documentation",
            "trust",
            "file an issue",
        )
        lines = [line.strip() for line in text.splitlines() if line.strip()]
        detail = [line for line in lines if not any(a in line for a in advice)]
        what = (
            one_line(detail[0].removeprefix("WeightsUnpickler error:").strip())
            if detail
            else "unsafe content"
        )
        return f"the safe loader refused it ({what.split('. ')[0].rstrip('.')})"
    if isinstance(exc, EOFError):
        return "it ends early (empty or truncated)"
    first = one_line(text).split(". ")[0].rstrip(".")  # torch appends advice after the first sentence
    return f"it cannot be loaded ({type(exc).__name__}: {first})"


def check_checkpoint(
    payload: dict[str, Any], ckpt_key: str, run_keys: Sequence[str], budget: Budget, covers: Mapping[str, int]
) -> None:
    """Raise `BadCheckpoint` unless `payload` is a checkpoint of this job (`ckpt_key`, its runs `run_keys`)
    that can be resumed within `budget`: its key, a step inside the budget, and records that, with the
    store's coverage (`covers`), hold every evaluation up to that step."""
    try:
        fmt = payload.get("format")
        if fmt not in (1, CHECKPOINT_FORMAT):
            raise BadCheckpoint(f"it has format {fmt!r}; this viac-bench reads 1 and {CHECKPOINT_FORMAT}")
        if payload.get("key") != ckpt_key:
            raise BadCheckpoint(
                f"it belongs to {payload.get('key')!r}, not to {ckpt_key} (renamed or copied?)"
            )
        step = payload.get("step")
        if not isinstance(step, int) or isinstance(step, bool) or not 0 < step <= budget.steps:
            raise BadCheckpoint(f"its step {step!r} is outside this run's budget (1 to {budget.steps})")
        carried_from = step if fmt == 1 else payload.get("carried_from", 0)
        if fmt != 1:
            _check_history(payload.get("history"), run_keys, budget, step, carried_from)
        for key in run_keys:
            if covers.get(key, 0) < carried_from:
                raise BadCheckpoint(
                    f"it is at step {step} and carries the evaluations after step {carried_from} only, but "
                    f"the store holds every evaluation only up to step {covers.get(key, 0)}"
                )
    except BadCheckpoint:
        raise
    except (AttributeError, KeyError, TypeError, ValueError) as exc:
        raise BadCheckpoint(f"it is malformed ({type(exc).__name__}: {one_line(str(exc))})") from exc


def _check_history(
    history: Any, run_keys: Sequence[str], budget: Budget, step: int, carried_from: int
) -> None:
    if not isinstance(history, dict) or sorted(history) != sorted(run_keys):
        have = sorted(history) if isinstance(history, dict) else type(history).__name__
        raise BadCheckpoint(f"it carries the records of {have}, not of the runs {sorted(run_keys)}")
    want = [s for s in evaluation_steps(budget.steps, budget.eval_every, step) if s > carried_from]
    for key in run_keys:
        for e in history[key]["evaluations"]:
            evaluation_row(key, e)  # each one as the store will take it
        for s, metrics in history[key]["train"]:
            metrics_row(key, int(s), metrics)
        steps = [int(e["step"]) for e in history[key]["evaluations"]]
        if steps != want:
            raise BadCheckpoint(
                f"run {key}: it carries {len(steps)} evaluation(s) (steps {_steps_text(steps)}), but its "
                f"step {step} needs the {len(want)} at steps {_steps_text(want)}"
            )
        late = [int(s) for s, _ in history[key]["train"] if int(s) > step]
        if late:
            raise BadCheckpoint(f"run {key}: it carries training records after its step {step} ({late[0]})")


def _steps_text(steps: Sequence[int]) -> str:
    return "none" if not steps else ", ".join(map(str, steps[:4])) + (", ..." if len(steps) > 4 else "")


def set_aside(path: Path) -> Path:
    """Move a checkpoint that cannot be resumed out of the way (`<name>.bad`, or `<name>.bad.N`), kept for
    inspection; returns where it went."""
    target = path.with_name(path.name + ".bad")
    n = 1
    while target.exists():
        target = path.with_name(f"{path.name}.bad.{n}")
        n += 1
    os.replace(path, target)
    return target


@dataclass
class _History:
    """What a job's checkpoint carries: per run key, its evaluations (`evaluation_fields`) and training
    records (step, `train_fields`) so far, and the step after which they start (`carried_from`, 0 unless the
    job resumed from a format-1 checkpoint, whose earlier evaluations only the store holds)."""

    evaluations: dict[str, list[dict[str, Any]]]
    train: dict[str, list[tuple[int, dict[str, Any]]]]
    carried_from: int = 0

    @classmethod
    def empty(cls, keys: Sequence[str], carried_from: int = 0) -> _History:
        return cls({k: [] for k in keys}, {k: [] for k in keys}, carried_from)

    @classmethod
    def of(cls, payload: dict[str, Any], keys: Sequence[str]) -> _History:
        if payload["format"] == 1:
            return cls.empty(keys, carried_from=int(payload["step"]))
        hist = payload["history"]
        train = {k: [(int(s), dict(m)) for s, m in hist[k]["train"]] for k in keys}
        return cls(
            {k: list(hist[k]["evaluations"]) for k in keys}, train, int(payload.get("carried_from", 0))
        )

    def payload(self) -> dict[str, Any]:
        history = {
            k: {"evaluations": self.evaluations[k], "train": [[s, m] for s, m in self.train[k]]}
            for k in self.evaluations
        }
        return {"history": history, "carried_from": self.carried_from}


def _global_rng_state() -> dict[str, Any]:
    import numpy as np
    import torch

    py = random.getstate()
    np_state = cast("tuple[Any, ...]", np.random.get_state(legacy=True))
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


def execute_job(
    job: Job,
    options: RunOptions,
    emit: Callable[[Event], None],
    should_stop: Callable[[], bool] = lambda: False,
) -> None:
    """What an executor's worker calls: run (or resume) one job, a run or a group of seeds trained in lockstep
    in this process (`viac_bench.loop.train`), each run reported under its own key as if it ran alone. A group
    checkpoints as one (under its group key); a failure of one seed (an env exception, a diverged value) fails
    every run of the group, since they share one process and one optimizer step. Never raises for a run's own
    failure: it becomes `Finished(failed)` with the error and the env step."""
    from viac_bench import loop

    specs = members(job)
    first, seeds = specs[0], [s.seed for s in specs]

    def start(device: str) -> Any:
        if isinstance(job, RunGroup):
            return loop.new_seeds_state(first.task, first.agent, seeds, first.budget, first.her, device)
        return loop.new_state(first.task, first.agent, first.seed, first.budget, first.her, device)

    def records(state: Any) -> Iterator[tuple[int, Any]]:
        return loop.train(
            first.task,
            first.agent,
            seeds,
            first.budget,
            train_every=options.train_every,
            state=state,
            env_workers=options.env_workers,
        )

    keys = {s.seed: s.key for s in specs}
    _execute(job.key, keys, first.budget, options, emit, should_stop, start, records)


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
    path = checkpoint_path(options.checkpoint_dir, ckpt_key)
    every = options.checkpoint_every or default_checkpoint_every(budget)
    last_seed = list(keys)[-1]
    run_keys = list(keys.values())
    state = None
    step = 0

    def finish(status: str, error: str | None = None, at: int | None = None) -> None:
        for key in run_keys:
            emit(Finished(key, status, error, at))

    try:
        torch.set_num_threads(max(1, options.torch_threads))
        allocator.tune()  # before provenance is taken: Started records what the run trained under
        device = devices.resolve(options.device)
        state, ckpt, history, notes = _resume(
            path, ckpt_key, run_keys, budget, options, lambda: start(device)
        )
        if ckpt is None:
            _seed_globals(next(iter(keys)))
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
                **history.payload(),
            }
            save_checkpoint(path, payload)
            for key in run_keys:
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
                history.evaluations[key].append(evaluation_fields(record, wall))
                emit(Evaluated(key, record, wall))
            else:
                where = f"training, step {step}" + (f", seed {seed}" if len(keys) > 1 else "")
                _check_finite(record.metrics, where)
                history.train[key].append((step, train_fields(record)))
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
        finish("failed", error_line(exc), at)


def _resume(
    path: Path,
    ckpt_key: str,
    run_keys: Sequence[str],
    budget: Budget,
    options: RunOptions,
    fresh: Callable[[], Any],
) -> tuple[Any, dict[str, Any] | None, _History, list[str]]:
    """The job's state: loaded from its checkpoint when there is one that passes `check_checkpoint` and
    loads, else fresh (a bad checkpoint is set aside). Returns the state, the checkpoint resumed (or None),
    the records it carries, and one-line notes for the log (temporaries removed, a checkpoint set aside)."""
    removed = remove_temporaries(path)
    notes = [f"removed {t.name}, left by a checkpoint write that never finished" for t in removed]
    state = fresh()
    try:
        ckpt = load_checkpoint(path)
        if ckpt is None:
            return state, None, _History.empty(run_keys), notes
        check_checkpoint(ckpt, ckpt_key, run_keys, budget, options.store_covers)
        try:
            state.load_state_dict(ckpt["run"])
            _set_global_rng_state(ckpt["globals"])
            history = _History.of(ckpt, run_keys)
        except Exception as exc:  # noqa: BLE001 - a checkpoint that does not fit this run
            why = f"{type(exc).__name__}: {one_line(str(exc))}"
            raise BadCheckpoint(f"it does not fit this run ({why})") from exc
        if state.step != ckpt["step"]:
            raise BadCheckpoint(f"it says step {ckpt['step']} but its state is at step {state.step}")
        return state, ckpt, history, notes
    except BadCheckpoint as exc:
        aside = set_aside(path)
        notes.append(f"checkpoint {path} set aside as {aside.name}: {exc}; the run restarts from step 0")
        return fresh(), None, _History.empty(run_keys), notes


def error_line(exc: BaseException) -> str:
    """A run's failure as the one line the store keeps; the machine's limits said as such."""
    limit = machine_limit(exc)
    text = f"{type(exc).__name__}: {one_line(str(exc))}"
    return f"the machine's limit: {limit} ({text})" if limit else text


# --- executors ------------------------------------------------------------------------------------------


class Executor(Protocol):
    """Runs jobs (RunSpecs, or RunGroups of seeds) somewhere and streams their events back to the driver, in
    any order across runs and in order within a run. Every run handed to `run` (each member of a group)
    ends with exactly one `Finished` event."""

    def run(self, jobs: Sequence[Job], options: RunOptions) -> Iterator[Event]: ...

    def cancel(self) -> None:
        """Ask every active run to checkpoint and stop (Ctrl-C); `run` keeps yielding until they have."""
        ...

    def abort(self) -> None:
        """Stop at once (a second Ctrl-C): `run` raises `viac_bench.errors.Aborted` at its next step, between
        events, after ending the active runs. Called from a signal handler: only set a flag."""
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
    """Record the plan, run what is not complete (everything with `force`), and store what comes back.

    Ctrl-C or SIGTERM asks the runs to checkpoint and stop (they end interrupted); a second one aborts
    (`Aborted`). A store that stops taking writes (a full disk, a lock held elsewhere: `FaultError`) stops
    the runs the same way and is raised once they have: what they did is in their checkpoints. Each event
    stored is then shown to the reporter and the tracker."""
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
    coverage = store.coverage([s.key for s in specs])
    done = store.completed([s.key for s in specs])
    for s in specs:
        if s.key in done and not force:
            summary.skipped.append(s.key)
            continue
        row = store.run(s.key)
        if row is not None and row.status == "completed" and not force and reporter is not None:
            reporter.message(f"{s.label}: marked completed but {_missing_text(coverage[s.key])}: redone")
        if force:
            store.reset_run(s.key)
            checkpoint_path(options.checkpoint_dir, s.key).unlink(missing_ok=True)
        todo.append(s)

    pending = {s.key for s in todo}
    jobs = group_seeds(todo, options.vectorize_seeds, options.checkpoint_dir)
    if force:  # a group's checkpoint, like a run's, is not resumed by a rerun
        for job in jobs:
            checkpoint_path(options.checkpoint_dir, job.key).unlink(missing_ok=True)
    covers = store.coverage(list(pending)) if force else coverage
    options = dataclasses.replace(options, store_covers={k: covers[k].covered_step for k in pending})

    def on_stop(signum: int, frame: Any) -> None:
        if summary.stop_requested:  # a second Ctrl-C: abort now
            executor.abort()
            return
        summary.stop_requested = True
        executor.cancel()
        if reporter is not None:
            what = "Ctrl-C" if signum == signal.SIGINT else signal.Signals(signum).name
            reporter.message(f"stopping ({what}): active runs checkpoint and stop ({what} again to abort)")

    fault: FaultError | None = None
    in_main = threading.current_thread() is threading.main_thread()
    previous = (
        {sig: signal.signal(sig, on_stop) for sig in (signal.SIGINT, signal.SIGTERM)} if in_main else {}
    )
    try:
        for event in executor.run(jobs, options):
            if fault is None:
                try:
                    _record(store, by_key[event.key], event, summary)
                except FaultError as exc:  # the store takes no more writes: stop the runs, keep their work
                    fault = exc
                    executor.cancel()
                    if reporter is not None:
                        reporter.message(f"{exc}; active runs checkpoint and stop")
            if isinstance(event, Finished):
                pending.discard(event.key)
            if reporter is not None:
                reporter.event(by_key[event.key], event)
            if tracker is not None:
                tracker.event(by_key[event.key], event)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        for key in pending:  # never started, or lost without a word: resumable next time
            with contextlib.suppress(FaultError):  # a store that takes no writes: status tells (no driver)
                store.finish_run(key, "interrupted", error="the driver stopped before the run finished")
            summary.interrupted.append(key)
    if fault is not None:
        raise fault
    return summary


def _missing_text(cov: Any) -> str:
    shown = ", ".join(map(str, cov.missing)) + (
        ", ..." if cov.expected - cov.stored > len(cov.missing) else ""
    )
    return f"the store misses {cov.expected - cov.stored} of its {cov.expected} evaluations (steps {shown})"


def _record(store: Any, spec: RunSpec, event: Event, summary: Summary) -> None:
    key = spec.key
    if isinstance(event, Started):
        store.resume_run(
            key,
            event.resumed_from,
            evaluations=event.evaluations,
            train_metrics=event.train_metrics,
            wall_s=event.wall_s,
            node=event.node,
            provenance=event.provenance,
        )
        summary.nodes[key] = event.node
    elif isinstance(event, Evaluated):
        store.add_evaluation(key, **evaluation_fields(event.record, event.wall_s))
        store.set_progress(key, event.record.step, event.wall_s)
    elif isinstance(event, Trained):
        store.add_train_metrics(key, event.record.step, train_fields(event.record))
        store.set_progress(key, event.record.step, event.wall_s)
    elif isinstance(event, Finished):
        status, error = event.status, event.error
        if status == "completed":  # completed means every evaluation of the budget is stored
            cov = store.coverage([key])[key]
            if not cov.complete:
                status, error = "failed", f"training ended but {_missing_text(cov)}; the next run redoes them"
        store.finish_run(key, status, error=error, error_step=event.error_step)
        if status == "completed":
            summary.completed.append(key)
        elif status == "failed":
            summary.failed[key] = f"step {event.error_step}: {error}"
        else:
            summary.interrupted.append(key)
