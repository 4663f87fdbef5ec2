"""Where runs execute. `LocalExecutor`: a pool of worker processes on this machine (the default).

A worker process runs one RunSpec through `viac_bench.runner.execute_run` and sends its events back over a
queue; the driver alone writes the store. Workers are started with the `spawn` method (no inherited torch
or env state), ignore Ctrl-C (the driver asks them to stop through an event, so they checkpoint first), and on
Linux die with the driver (PR_SET_PDEATHSIG): a driver killed with SIGKILL leaves no orphan to race the next
`viac-bench run` over the same checkpoint.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import queue as queue_mod
import signal
import sys
from collections.abc import Iterator, Sequence
from typing import Any

from viac_bench.runner import Event, Finished, RunOptions, RunSpec, execute_run

#: Executors selectable by `viac-bench run --executor`; each value is `module:class`.
EXECUTORS = {"local": "viac_bench.executors:LocalExecutor"}


def _die_with_parent() -> None:
    if not sys.platform.startswith("linux"):
        return
    with contextlib.suppress(OSError, AttributeError):
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def _worker(spec: RunSpec, options: RunOptions, events: Any, stop: Any, parent: int) -> None:
    _die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if os.getppid() != parent:  # the driver died before we got here
        return
    execute_run(spec, options, events.put, stop.is_set)


class LocalExecutor:
    """Up to `workers` runs at a time, each in its own process."""

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = workers
        self._ctx = mp.get_context("spawn")
        self._stop = self._ctx.Event()

    def cancel(self) -> None:
        self._stop.set()

    def run(self, specs: Sequence[RunSpec], options: RunOptions) -> Iterator[Event]:
        events = self._ctx.Queue()
        waiting = list(specs)
        active: dict[str, Any] = {}
        try:
            while waiting or active:
                while waiting and len(active) < self.workers and not self._stop.is_set():
                    spec = waiting.pop(0)
                    proc = self._ctx.Process(
                        target=_worker,
                        args=(spec, options, events, self._stop, os.getpid()),
                        name=f"viac-run-{spec.key}",
                    )
                    proc.start()
                    active[spec.key] = proc
                if self._stop.is_set():
                    waiting.clear()  # never started: the driver marks them interrupted (resumable)
                try:
                    event = events.get(timeout=0.5)
                except queue_mod.Empty:
                    yield from self._reap(active, events)
                    continue
                if isinstance(event, Finished):
                    active.pop(event.key).join()
                yield event
        finally:
            for proc in active.values():  # an aborted driver (second Ctrl-C, an exception) takes them down
                if proc.is_alive():
                    proc.terminate()
                proc.join(timeout=10)

    @staticmethod
    def _reap(active: dict[str, Any], events: Any) -> Iterator[Event]:
        """Workers that died without a `Finished` (OOM killer, SIGKILL): drain their events, fail them."""
        dead = [k for k, p in active.items() if not p.is_alive()]
        if not dead:
            return
        while True:
            try:
                event = events.get_nowait()
            except queue_mod.Empty:
                break
            if isinstance(event, Finished) and event.key in active:
                active.pop(event.key).join()
            yield event
        for key in dead:
            if key in active:
                proc = active.pop(key)
                proc.join()
                code = proc.exitcode
                why = f"signal {-code}" if code is not None and code < 0 else f"exit code {code}"
                yield Finished(
                    key, "failed", f"worker process died ({why}); resumes from its last checkpoint"
                )
