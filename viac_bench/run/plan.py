"""The plan of a campaign: a grid of RunSpecs (task x agent x seed, each with a stable key), the groups of
seeds that train together, and the options runs execute with.

    specs = grid(suite, tasks, agents, seeds, budget_for)      # plain product, each with a stable key
    jobs = group_seeds(specs, size, checkpoint_dir)            # runs alone, or RunGroups of seeds

Torch-free: the driver imports it without loading torch.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from viac_bench.contracts import Budget, TaskSpec
from viac_bench.learning.her import label_suffix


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
    """The plain product task x agent x seed. `agents` are parsed specs
    (`viac_bench.core.agentspec.AgentSpec`);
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
    from viac_bench.core import agentspec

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


@dataclass(frozen=True)
class RunOptions:
    """How runs execute (not part of a run's identity: changing these never changes a run key)."""

    checkpoint_dir: Path
    checkpoint_every: int | None = None
    """Env steps between checkpoints (at evaluation steps); None: `default_checkpoint_every`."""
    torch_threads: int = 1
    train_every: int = 1_000
    """Env steps between training-metric records (and progress reports)."""
    track_every: int | None = None
    """Updates between the training metrics sent to the trackers alone (`--track-every`); None: none (no
    tracker)."""
    keep_checkpoints: bool = False
    """Keep a completed run's last checkpoint (it holds the replay buffer: often large)."""
    device: str | None = None
    """Torch device runs train on (`viac_bench.run.devices`): None or `auto` picks CUDA when the worker
    sees a GPU
    (resolved in each worker, so a Ray cluster's GPU nodes use theirs), else the CPU."""
    vectorize_seeds: int = 1
    """Seeds of one (task, agent) trained together in one process (`group_seeds`); 1: each run alone."""
    env_workers: int = 0
    """Step a job's envs in worker processes, one per env, at most this many at once
    (`viac_bench.run.vector_envs.make_envs`); 0: in the job's own process. The records are the same either
    way."""
    store_covers: Mapping[str, int] = field(default_factory=dict)
    """Per run key, the env step up to which the store held every evaluation when the driver started
    (`Store.coverage`): what a checkpoint that does not carry its records (format 1) is checked against."""


def default_checkpoint_every(budget: Budget) -> int:
    """Every evaluation, or every k-th one so that a run writes at most about 20 checkpoints."""
    evals = max(1, math.ceil(budget.steps / budget.eval_every))
    return budget.eval_every * max(1, math.ceil(evals / 20))


def checkpoint_path(checkpoint_dir: Path, key: str) -> Path:
    """Where the checkpoint of run or group `key` lives."""
    return Path(checkpoint_dir) / f"{key}.pt"
