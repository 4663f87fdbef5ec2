"""What every executor has in common (`PoolExecutor`): the scheduling, cancellation and retry rules; each
executor says only how to start one attempt of a job, how its events come back and how to tell that its
worker died."""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from viac_bench.contracts.errors import Aborted, machine_limit, machine_limit_error
from viac_bench.run.events import Event, Finished, Log
from viac_bench.run.plan import Job, RunOptions, members

#: How many times a run whose worker died (SIGKILL, the OOM killer, a lost node) is restarted from its last
#: checkpoint within one `viac-bench run` before it is marked failed.
DEFAULT_MAX_RETRIES = 2

#: The exit status of a local worker that ran out of memory where it could not send a word (starting up, or
#: sending the end of its runs): a deterministic resource failure, so its runs fail instead of restarting.
EXIT_UNREPORTED = 75


@dataclass(frozen=True)
class WorkerDied:
    """What an executor's `_collect` reports when a run's worker ended without a `Finished` event."""

    key: str
    why: str
    retry: bool = True
    """False for a failure that a restart would meet again (the machine's limit, met deterministically)."""


@dataclass
class Attempt:
    """One active job: the job, which attempt this is (1 for the first), the executor's handle on it and
    the run keys of the job that have not sent `Finished` yet."""

    spec: Job
    number: int
    handle: Any
    unfinished: set[str]


class PoolExecutor(ABC):
    """The scheduling every executor shares (the `viac_bench.run.driver.Executor` protocol).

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
        if died.retry and attempt.number <= self.max_retries and not self.stopping:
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
        if not died.retry:  # not restarted: it would meet the same limit again
            why = f"its worker died: {died.why}; resumes from its last checkpoint"
        for key in sorted(attempt.unfinished):
            yield Finished(key, "failed", why)
