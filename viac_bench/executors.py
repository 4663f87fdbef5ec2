"""Where runs execute. `LocalExecutor`: a pool of worker processes on this machine (the default);
`viac_bench.ray_executor.RayExecutor`: Ray tasks on a cluster. Both are a `PoolExecutor`: the scheduling,
cancellation and retry rules below are theirs in common; each says only how to start one attempt of a run,
how its events come back and how to tell that its worker died.

A local worker process runs one job (a RunSpec, or a RunGroup of seeds) through
`viac_bench.runner.execute_job` and sends its events back over a queue; the driver alone writes the store.
Workers are started with the `spawn` method (no inherited torch or env state), ignore Ctrl-C and SIGTERM
(the driver asks them to stop through an event, so they checkpoint first), and on Linux die with the driver
(PR_SET_PDEATHSIG): a driver killed with SIGKILL leaves no orphan to race the next `viac-bench run` over the
same checkpoint.
"""

from __future__ import annotations

import contextlib
import dataclasses
import multiprocessing as mp
import multiprocessing.connection as mp_connection
import os
import pickle
import signal
import sys
from abc import ABC, abstractmethod
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any, cast

from viac_bench.errors import Aborted, machine_limit, machine_limit_error
from viac_bench.runner import Event, Finished, Job, Log, RunOptions, execute_job, members

#: Executors selectable by `viac-bench run --executor`; each value is `module:class`, a class with
#: `from_args(args, runs)` (see `LocalExecutor.from_args`). Modules are imported only when selected.
EXECUTORS = {
    "local": "viac_bench.executors:LocalExecutor",
    "ray": "viac_bench.ray_executor:RayExecutor",
}

#: How many times a run whose worker died (SIGKILL, the OOM killer, a lost node) is restarted from its last
#: checkpoint within one `viac-bench run` before it is marked failed.
DEFAULT_MAX_RETRIES = 2


@dataclass(frozen=True)
class WorkerDied:
    """What an executor's `_collect` reports when a run's worker ended without a `Finished` event."""

    key: str
    why: str


@dataclass
class Attempt:
    """One active job: the job, which attempt this is (1 for the first), the executor's handle on it and
    the run keys of the job that have not sent `Finished` yet."""

    spec: Job
    number: int
    handle: Any
    unfinished: set[str]


class PoolExecutor(ABC):
    """The scheduling every executor shares (the `viac_bench.runner.Executor` protocol).

    At most `workers` runs at a time, in plan order; none is started after `cancel()` (the driver marks those
    interrupted); a run whose worker dies without finishing is started again, so it resumes from its last
    checkpoint, up to `max_retries` times, then it is failed (and resumes at the next `viac-bench run`).
    The events of a dead attempt that got through stay: the next attempt's `Started.resumed_from` makes the
    driver drop what the store holds after that checkpoint, so no evaluation is lost or stored twice.
    """

    def __init__(self, workers: int, max_retries: int = DEFAULT_MAX_RETRIES) -> None:
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        if max_retries < 0:
            raise ValueError(f"max_retries must be >= 0, got {max_retries}")
        self.workers = workers
        self.max_retries = max_retries
        self._abort_requested = False

    def abort(self) -> None:
        """Stop at once (a second Ctrl-C): `run` ends the active runs and raises `Aborted` at its next step.
        Called from a signal handler: only sets a flag."""
        self._abort_requested = True

    # --- what each executor says ---

    @abstractmethod
    def cancel(self) -> None:
        """Ask every active run to checkpoint and stop. Called from a signal handler: only set a flag."""

    @property
    @abstractmethod
    def stopping(self) -> bool:
        """Whether `cancel()` was called."""

    @abstractmethod
    def _launch(self, spec: Job, options: RunOptions, number: int) -> Any:
        """Start attempt `number` of a job; returns its handle."""

    @abstractmethod
    def _collect(self, active: dict[str, Attempt], timeout: float) -> Iterator[Event | WorkerDied]:
        """Events of the active runs (waiting up to `timeout` for the first), and `WorkerDied` for a run
        whose worker ended without a `Finished` event, after every event it sent."""

    def _release(self, handle: Any) -> None:  # noqa: B027 - optional hook
        """A run's attempt has ended (it sent `Finished`, or its worker died)."""

    @abstractmethod
    def _abort(self, handles: list[Any]) -> None:
        """The driver is leaving with runs still active (a second Ctrl-C, an exception): take them down."""

    # --- the shared loop ---

    def run(self, specs: Sequence[Job], options: RunOptions) -> Iterator[Event]:
        waiting = list(specs)
        active: dict[str, Attempt] = {}  # by job key
        owner: dict[str, str] = {}  # run key -> its job's key
        try:
            while waiting or active:
                while waiting and len(active) < self.workers and not self.stopping:
                    job = waiting.pop(0)
                    keys = {s.key for s in members(job)}
                    owner.update(dict.fromkeys(keys, job.key))
                    active[job.key] = Attempt(job, 1, self._start(job, options, 1), keys)
                if self.stopping:
                    waiting.clear()  # never started: the driver marks them interrupted (resumable)
                for item in self._collect(active, timeout=0.5):
                    self._check_abort(len(active))
                    if isinstance(item, WorkerDied):
                        yield from self._died(active, item, options)
                        continue
                    if not isinstance(item, Finished):
                        yield item
                        continue
                    # A Finished under a job's own key (an executor's verdict on the whole job) ends each run.
                    attempt = active.get(owner.get(item.key, item.key))
                    runs = [item.key] if item.key in owner or attempt is None else sorted(attempt.unfinished)
                    for key in runs:
                        if attempt is not None:
                            attempt.unfinished.discard(key)
                        yield dataclasses.replace(item, key=key)
                    if attempt is not None and not attempt.unfinished:
                        self._release(active.pop(attempt.spec.key).handle)
                self._check_abort(len(active))
        finally:
            if active:
                self._abort([a.handle for a in active.values()])

    def _check_abort(self, active: int) -> None:
        """Between events (never inside a store write of the driver): raise `Aborted` when asked to."""
        if self._abort_requested:
            raise Aborted(
                f"aborted (asked twice to stop): {active} active job(s) ended at once; what is stored stays, "
                "and each run resumes from its last checkpoint at the next `viac-bench run`"
            )

    def _start(self, spec: Job, options: RunOptions, number: int) -> Any:
        """`_launch`, with the OS refusing a process or a thread said as the machine's limit."""
        try:
            return self._launch(spec, options, number)
        except (OSError, RuntimeError, MemoryError) as exc:
            if machine_limit(exc) is None:
                raise
            raise machine_limit_error(exc, f"starting a worker for {spec.label}") from exc

    def _died(self, active: dict[str, Attempt], died: WorkerDied, options: RunOptions) -> Iterator[Event]:
        attempt = active[died.key]
        self._release(attempt.handle)
        if attempt.number <= self.max_retries and not self.stopping:
            number = attempt.number + 1
            for key in sorted(attempt.unfinished):
                yield Log(
                    key,
                    f"worker died ({died.why}); attempt {number} of {self.max_retries + 1} resumes from the "
                    "last checkpoint",
                )
            attempt.number, attempt.handle = number, self._start(attempt.spec, options, number)
            return
        del active[died.key]
        tries = f", attempt {attempt.number} of {attempt.number}" if attempt.number > 1 else ""
        why = f"worker died ({died.why}{tries}); resumes from its last checkpoint"
        for key in sorted(attempt.unfinished):
            yield Finished(key, "failed", why)


def _die_with_parent() -> None:
    if not sys.platform.startswith("linux"):
        return
    with contextlib.suppress(OSError, AttributeError):
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def _worker(spec: Job, options: RunOptions, events: Any, stop: Any, parent: int) -> None:
    _die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a `kill` of the whole group: the driver decides
    if os.getppid() != parent:  # the driver died before we got here
        return
    execute_job(spec, options, events.send, stop.is_set)
    events.close()


@dataclass
class _LocalWorker:
    """One attempt's process and the read end of its own pipe. Each worker writes only to its own pipe: a
    worker SIGKILLed in the middle of a write can break nothing but that pipe (with one queue shared by all
    workers, it died holding the queue's lock and every later worker blocked on it forever)."""

    proc: Any
    reader: Any
    ended: bool = False
    """Its pipe reached end of file (the worker exited, or its last message was cut short)."""


class LocalExecutor(PoolExecutor):
    """Up to `workers` runs at a time, each in its own process."""

    def __init__(
        self, workers: int, max_retries: int = DEFAULT_MAX_RETRIES, torch_threads: int | None = None
    ) -> None:
        super().__init__(workers, max_retries)
        self.torch_threads = torch_threads or max(1, (os.cpu_count() or 1) // workers)
        """Torch threads per run that keep the machine from being oversubscribed (`viac-bench run`)."""
        self._ctx = mp.get_context("spawn")
        self._stop = self._ctx.Event()

    @classmethod
    def from_args(cls, args: Any, runs: int) -> LocalExecutor:
        """From `viac-bench run`'s flags (already validated), for `runs` runs to do."""
        cores = os.cpu_count() or 1
        workers = args.workers or max(1, min(cores, runs))
        return cls(workers, args.max_retries, args.torch_threads)

    def cancel(self) -> None:
        self._stop.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def _launch(self, spec: Job, options: RunOptions, number: int) -> _LocalWorker:
        reader, writer = self._ctx.Pipe(duplex=False)
        proc = self._ctx.Process(
            target=_worker,
            args=(spec, options, writer, self._stop, os.getpid()),
            name=f"viac-run-{spec.key}",
        )
        proc.start()
        writer.close()  # the worker holds the only write end: its exit is the reader's end of file
        return _LocalWorker(proc, reader)

    def _collect(self, active: dict[str, Attempt], timeout: float) -> Iterator[Event | WorkerDied]:
        readers = {a.handle.reader: key for key, a in active.items() if not a.handle.ended}
        for ready in mp_connection.wait(list(readers), timeout=timeout):
            reader = cast(mp_connection.Connection, ready)  # wait() gives back what it was given
            worker = active[readers[reader]].handle
            try:
                while reader.poll():  # everything it sent so far, in order
                    yield reader.recv()
            except (EOFError, OSError, pickle.UnpicklingError):
                worker.ended = True  # it exited (or died mid-message): nothing more will come
        # A worker whose pipe ended with no `Finished` died (OOM killer, SIGKILL): after every event it sent.
        for key in [k for k, a in active.items() if a.handle.ended]:
            worker = active[key].handle
            worker.proc.join()
            code = worker.proc.exitcode
            why = f"signal {-code}" if code is not None and code < 0 else f"exit code {code}"
            yield WorkerDied(key, why)

    def _release(self, handle: Any) -> None:
        handle.proc.join()
        handle.reader.close()

    def _abort(self, handles: list[Any]) -> None:
        for worker in handles:
            if worker.proc.is_alive():
                worker.proc.kill()  # workers ignore SIGTERM; a checkpoint write is atomic, so SIGKILL is safe
            worker.proc.join(timeout=10)
            worker.reader.close()
