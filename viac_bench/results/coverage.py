"""Which evaluations a run's budget defines, and which of them a run holds in the store.

"Completed" means every evaluation of the budget is stored (`Coverage.complete`), and a checkpoint is
checked for carrying every evaluation up to its step (`viac_bench.run.checkpoint`): both read the schedule
here.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any


def evaluation_steps(steps: int, eval_every: int, upto: int | None = None) -> list[int]:
    """The env steps at which a run of `steps` evaluates (`viac_bench.run.loop.run_one`): every `eval_every`
    steps and at the end; only those <= `upto` when given."""
    last = steps if upto is None else min(upto, steps)
    out = list(range(eval_every, last + 1, eval_every))
    if last == steps and steps % eval_every:
        out.append(steps)
    return out


@dataclass(frozen=True)
class Coverage:
    """Which of its budget's evaluations a run holds in the store."""

    stored: int
    """Evaluations of the schedule that are stored."""
    expected: int
    """Evaluations the budget defines (`evaluation_steps`)."""
    covered_step: int
    """The largest env step up to which every evaluation is stored (0: not even the first)."""
    missing: tuple[int, ...]
    """The first few missing evaluation steps (empty when complete)."""

    @property
    def complete(self) -> bool:
        return self.stored == self.expected


def coverage_of(budget: Mapping[str, Any], have: set[int]) -> Coverage:
    """The coverage of a run of `budget` (its stored JSON object) that holds evaluations at the env steps
    `have`."""
    if "eval_every" not in budget:  # a run declared without a schedule: what is stored is all there is
        return Coverage(len(have), len(have), max(have, default=0), ())
    schedule = evaluation_steps(int(budget["steps"]), int(budget["eval_every"]))
    missing = [s for s in schedule if s not in have]
    if not missing:
        return Coverage(len(schedule), len(schedule), schedule[-1] if schedule else 0, ())
    first = schedule.index(missing[0])
    covered = schedule[first - 1] if first else 0
    return Coverage(len(schedule) - len(missing), len(schedule), covered, tuple(missing[:5]))
