"""What one `viac-bench run` asks for, as one typed value: `RunRequest`.

The command line's flags and an experiment file (`viac_bench.run.experiment`) both give values by the same
names, the destinations of `run`'s parser; `RunRequest.layered` lays the command line over the file and the
defaults below both. What the request means is decided further on, each field where it is used:
`viac_bench.run.plan.build_plan` turns the campaign's fields into the plan, `viac_bench.run.campaign` checks
and applies the ones of how it runs. Two invocations that ask the same are equal requests, whichever way
each was written.

    request, from_file = RunRequest.layered(vars(args), experiment_values)
    plan = build_plan(request)
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from viac_bench.contracts.errors import UsageError
from viac_bench.results.store import DEFAULT_STORE

#: The fields a flag or key may give one value or more of: stored as tuples, so a request is hashable.
_MANY = ("tasks", "agents", "task_budget", "track")
#: The two ways to name seeds: a command line that gives either one replaces both of a file's.
_SEED_FIELDS = ("seeds", "seed_list")


@dataclass(frozen=True)
class RunRequest:
    """One campaign and how to run it, as the flags (or an experiment file's keys) spell it: each field is a
    flag's destination, unchecked; None is "not given" where the meaning of the default depends on the rest
    (the suite's preset, the preset's seeds, the machine's cores). What one invocation asks of the terminal
    (`--dry-run`, `--yes`) is not part of it: an experiment file cannot say it."""

    suite: str
    # --- the campaign: what the plan is built from (`viac_bench.run.plan.build_plan`)
    tasks: tuple[str, ...] | None = None
    """Task ids or short names of the suite; None: all of its tasks."""
    agents: tuple[str, ...] | None = None
    """Agent specs; None: the suite's comparison for the preset."""
    seeds: int | None = None
    """Seeds 0..N-1; None (and no `seed_list`): the preset's count."""
    seed_list: str | None = None
    """Comma-separated seeds, e.g. `0,1,5` (exclusive with `seeds`)."""
    preset: str | None = None
    """Budget preset; None: the suite's default."""
    her: str | None = None
    """Hindsight relabeling spec for the goal-conditioned tasks; None: each task's own."""
    steps: int | None = None
    eval_every: int | None = None
    eval_episodes: int | None = None
    learning_starts: int | None = None
    """The plan-wide budget fields; None: the preset's (learning_starts: the preset's, else the agent's)."""
    task_budget: tuple[str, ...] = ()
    """`TASK:KEY=N[,KEY=N...]` items: one task's budget fields, over the plan-wide ones."""
    # --- how it runs (`viac_bench.run.campaign`): never part of a run's identity
    workers: int | None = None
    torch_threads: int | None = None
    executor: str = "local"
    vectorize_seeds: str = "auto"
    env_workers: int | None = None
    device: str = "auto"
    max_retries: int = 2
    ray_address: str | None = None
    cpus_per_run: float | None = None
    gpus_per_run: float | None = None
    store: str = str(DEFAULT_STORE)
    checkpoint_dir: str | None = None
    checkpoint_every: int | None = None
    keep_checkpoints: bool = False
    force: bool = False
    no_probe: bool = False
    log_every: float = 30.0
    track: tuple[str, ...] = ()
    track_every: int = 100

    @classmethod
    def layered(
        cls, command_line: Mapping[str, Any], file: Mapping[str, Any] | None = None
    ) -> tuple[RunRequest, frozenset[str]]:
        """The request whose every field is the command line's value, else the experiment file's, else the
        default; a value of None is one not given (how `run`'s parser leaves a flag out). A command line that
        names seeds either way replaces both of the file's ways. Keys of either mapping that are not fields
        (the parser's `config`, `dry_run`, ...) are ignored. Returns the fields whose value the file gave, so
        that an error can name the file's key. No suite in either is a one-line UsageError."""
        names = {f.name for f in dataclasses.fields(cls)}
        given = {k: v for k, v in command_line.items() if k in names and v is not None}
        from_file: dict[str, Any] = {}
        for name, value in (file or {}).items():
            if name not in names or value is None or name in given:
                continue
            if name in _SEED_FIELDS and any(s in given for s in _SEED_FIELDS):
                continue
            from_file[name] = value
        values = {**from_file, **given}
        if "suite" not in values:
            raise UsageError('--suite is required (or suite = "NAME" in the --config file)')
        for name in _MANY:
            if name in values:
                values[name] = tuple(values[name])
        return cls(**values), frozenset(from_file)
