"""What every checker of `viac_bench.testing` shares: the error it raises, how it collects the problems it
finds into that error, and how it compares two rollouts."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np


class ConformanceError(AssertionError):
    """A task, agent or operator breaks the contract; the message lists each problem on its own line."""


Expect = Callable[[bool, str], None]
"""`expect(cond, msg)`: note `msg` as a problem where `cond` is false."""


def expecter(problems: list[str]) -> Expect:
    """`expect(cond, msg)`: note `msg` among `problems` where `cond` is false, so a check goes on past a
    broken promise and reports every one it finds."""

    def expect(cond: bool, msg: str) -> None:
        if not cond:
            problems.append(msg)

    return expect


@contextmanager
def conformance(subject: str, contract: str, catch: bool = True) -> Iterator[list[str]]:
    """Collect the problems a check finds, then raise one `ConformanceError` listing them all::

        with conformance(f"task {spec.id}", "the task interface") as problems:
            problems.append("...")  # -> "task X breaks the task interface:\\n  ..."

    With `catch`, anything the block raises (the checked code crashing) is one more problem, reported with
    those found before it; without, it propagates as raised (a checker that only gathers the verdicts of
    other checkers, which catch their own)."""
    problems: list[str] = []
    try:
        yield problems
    except Exception as exc:  # noqa: BLE001 - a crash is one more broken promise, reported with the others
        if not catch:
            raise
        problems.append(f"raised {type(exc).__name__}: {exc}")
    if problems:
        raise ConformanceError(f"{subject} breaks {contract}:\n  " + "\n  ".join(problems))


def nested(exc: ConformanceError) -> str:
    """The message of one check's `ConformanceError` as a single problem of an enclosing check (a task's in
    its suite's, an agent's in its operator's): its own lines indented one level further."""
    return str(exc).replace("\n", "\n  ")


def same(a: list[np.ndarray], b: list[np.ndarray]) -> bool:
    """Two rollouts saw equal observations at every step."""
    return all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
