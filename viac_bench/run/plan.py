"""The plan of a campaign: what a `RunRequest` asks for resolved and checked (`build_plan`), its grid of
RunSpecs (task x agent x seed, each with a stable key), the groups of seeds that train together, and the
options runs execute with.

    plan = build_plan(request)                                  # names resolved, every campaign field checked
    specs = plan.grid()                                         # plain product, each with a stable key
    jobs = group_seeds(specs, size, checkpoint_dir)             # runs alone, or RunGroups of seeds

Each field of the request is checked here, where it is used; a bad one is a one-line UsageError naming the
flag and the valid choices. Torch-free: the driver imports it without loading torch.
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

from viac_bench.contracts import Budget, Suite, TaskSpec
from viac_bench.contracts.errors import UsageError
from viac_bench.core import agentspec, registry
from viac_bench.learning import her as her_
from viac_bench.learning.her import label_suffix
from viac_bench.run.request import RunRequest

#: The largest count or seed a run takes: SQLite stores integers in 64 bits.
MAX_INT = 2**63 - 1
#: The most runs one `viac-bench run` plans (the grid is built in memory before anything starts).
MAX_RUNS = 100_000
#: The most episodes one evaluation runs (the paper's protocol uses 10).
MAX_EVAL_EPISODES = 10_000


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


def default_checkpoint_every(budget: Budget) -> int:
    """Every evaluation, or every k-th one so that a run writes at most about 20 checkpoints."""
    evals = max(1, math.ceil(budget.steps / budget.eval_every))
    return budget.eval_every * max(1, math.ceil(evals / 20))


def checkpoint_path(checkpoint_dir: Path, key: str) -> Path:
    """Where the checkpoint of run or group `key` lives."""
    return Path(checkpoint_dir) / f"{key}.pt"


# --- the plan a request asks for -------------------------------------------------------------------------


@dataclass(frozen=True)
class Plan:
    """A campaign resolved and checked: the suite, its tasks, the parsed agent specs and the seeds, and the
    budget of each task (its preset, then the plan-wide flags, then its own `--task-budget`)."""

    suite: Suite
    tasks: tuple[TaskSpec, ...]
    agents: tuple[agentspec.AgentSpec, ...]
    seeds: tuple[int, ...]
    preset: str
    overrides: Mapping[str, int]
    """The plan-wide budget fields the request sets (`--steps`, ...), by Budget field."""
    her: Mapping[str, str | None] = field(default_factory=dict)
    """Each task's canonical HER spec by task id (None: off); see `viac_bench.learning.her.for_tasks`."""
    task_overrides: Mapping[str, Mapping[str, int]] = field(default_factory=dict)
    """`--task-budget`'s fields by task id; they win over the plan-wide `overrides` on their task."""

    def budget_for(self, task: TaskSpec) -> Budget:
        fields = {**self.overrides, **self.task_overrides.get(task.id, {})}
        return dataclasses.replace(self.suite.budget(self.preset, task), **fields)

    def sets(self, field: str, task: TaskSpec) -> str | None:
        """The flag that set `field` of `task`'s budget (None: the preset or the agent did)."""
        if field in self.task_overrides.get(task.id, {}):
            return "--task-budget"
        return "--" + field.replace("_", "-") if field in self.overrides else None

    def her_for(self, task: TaskSpec) -> str | None:
        return self.her.get(task.id)

    def her_text(self) -> str:
        """The plan line's HER part: which spec runs on how many tasks (empty when HER is off)."""
        on: dict[str, int] = {}
        for spec in self.her.values():
            if spec is not None:
                on[spec] = on.get(spec, 0) + 1
        return "".join(f"; HER {spec} on {n} task(s)" for spec, n in sorted(on.items()))

    def grid(self) -> list[RunSpec]:
        """The plan's runs: `grid` of its tasks x agents x seeds, each with its task's budget and HER."""
        return grid(self.suite.name, self.tasks, self.agents, self.seeds, self.budget_for, self.her_for)

    def learning_starts(self, task: TaskSpec, agent: agentspec.AgentSpec) -> tuple[int, str]:
        """The random-action steps of `agent`'s runs on `task`, and what set them: a flag, the preset, or the
        agent's own default (`Budget.learning_starts_source`: the one statement of that rule)."""
        starts, source = self.budget_for(task).learning_starts_source(agent.config)
        where = self.sets("learning_starts", task)
        if where is None:
            where = f"{agent.algorithm}'s default" if source == "agent" else f"preset {self.preset}"
        return starts, where


def build_plan(request: RunRequest) -> Plan:
    """The plan `request` asks for, every campaign field checked (nothing is run or stored yet) and every
    name resolved; a bad field is one UsageError naming it."""
    suite = registry.get_suite(request.suite)
    preset = request.preset or suite.default_preset
    if preset not in suite.presets:
        raise UsageError(f"unknown preset {preset!r}; valid: {', '.join(suite.presets)}")
    tasks = tuple(suite.task(t) for t in request.tasks) if request.tasks else tuple(suite.tasks)
    if len({t.id for t in tasks}) != len(tasks):
        raise UsageError("--tasks names one task twice")
    for t in tasks:
        missing = t.missing_requirements()
        if missing:
            raise UsageError(
                f"task {t.id} needs {', '.join(missing)}, which is not installed; install: {t.install}"
            )
    agents = tuple(agentspec.parse(a) for a in (request.agents or suite.comparison(preset)))
    canon = [a.canonical for a in agents]
    dupes = sorted({c for c in canon if canon.count(c) > 1})
    if dupes:
        raise UsageError(f"--agents names {dupes[0]!r} twice (as canonical specs)")
    overrides = budget_overrides(request)
    seeds = parse_seeds(request.seeds, request.seed_list, suite.presets[preset].seeds)
    runs = len(tasks) * len(agents) * len(seeds)
    if runs > MAX_RUNS:
        raise UsageError(
            f"the plan has {runs:,} runs ({len(tasks)} tasks x {len(agents)} agents x {len(seeds)} seeds), "
            f"more than one `viac-bench run` takes ({MAX_RUNS:,}); split it"
        )
    her = her_.for_tasks(tasks, request.her, tasks_named=bool(request.tasks))
    task_overrides = parse_task_budgets(request.task_budget, suite, tasks)
    plan = Plan(suite, tasks, agents, tuple(seeds), preset, overrides, her, task_overrides)
    check_agents_fit_tasks(plan)
    check_learning_starts(plan)
    return plan


def check_positive(name: str, value: int | None) -> None:
    """A count flag `name` given as `value` (None: not given) is > 0 and fits SQLite's integers."""
    if value is not None and value <= 0:
        raise UsageError(f"{name} must be > 0, got {value}")
    if value is not None and value > MAX_INT:
        raise UsageError(f"{name} must be at most 2^63 - 1 (SQLite's integers), got {value}")


def budget_overrides(request: RunRequest) -> dict[str, int]:
    """The plan-wide budget fields `request` sets (`--steps`, `--eval-every`, `--eval-episodes`,
    `--learning-starts`), each in range, by Budget field."""
    for name in ("steps", "eval_every", "eval_episodes"):
        check_positive("--" + name.replace("_", "-"), getattr(request, name))
    overrides = {
        k: getattr(request, k) for k in ("steps", "eval_every", "eval_episodes") if getattr(request, k)
    }
    if request.learning_starts is not None:
        if request.learning_starts < 0:
            raise UsageError(f"--learning-starts must be >= 0, got {request.learning_starts}")
        if request.learning_starts > MAX_INT:
            raise UsageError(f"--learning-starts must be at most 2^63 - 1, got {request.learning_starts}")
        overrides["learning_starts"] = request.learning_starts
    if request.eval_episodes is not None and request.eval_episodes > MAX_EVAL_EPISODES:
        raise UsageError(
            f"--eval-episodes must be at most {MAX_EVAL_EPISODES:,}, got {request.eval_episodes}"
        )
    return overrides


#: The budget fields `--task-budget` sets, as its KEY=N items spell them.
TASK_BUDGET_KEYS = {
    "steps": "steps",
    "eval-every": "eval_every",
    "eval-episodes": "eval_episodes",
    "learning-starts": "learning_starts",
}


def parse_task_budgets(
    specs: Sequence[str], suite: Suite, tasks: Sequence[TaskSpec]
) -> dict[str, dict[str, int]]:
    """`--task-budget TASK:KEY=N[,KEY=N...]` (repeatable): one task's budget fields, by task id. A campaign
    whose tasks need different budgets (a sparse task that needs more steps) is then one plan and one file. A
    task of the suite that the plan leaves out is no error (its budget goes unused), so that one campaign file
    also serves `--tasks` runs of part of it."""
    out: dict[str, dict[str, int]] = {}
    for spec in specs:
        name, sep, body = spec.partition(":")
        if not sep or not name or not body:
            raise UsageError(
                f"--task-budget {spec!r}: expected TASK:KEY=N[,KEY=N...], e.g. "
                f"{tasks[0].name}:steps=10000,eval-every=1000"
            )
        task = suite.task(name)
        if task.id in out:
            raise UsageError(f"--task-budget names {task.id} twice")
        fields: dict[str, int] = {}
        for item in body.split(","):
            key, _, text = (part.strip() for part in item.partition("="))
            if key not in TASK_BUDGET_KEYS:
                raise UsageError(
                    f"--task-budget {spec!r}: unknown key {key!r}; valid: {', '.join(TASK_BUDGET_KEYS)}"
                )
            budget_field = TASK_BUDGET_KEYS[key]
            if budget_field in fields:
                raise UsageError(f"--task-budget {spec!r}: {key} given twice")
            try:
                value = int(text)
            except ValueError:
                raise UsageError(f"--task-budget {spec!r}: {key} must be an integer, got {text!r}") from None
            lowest = 0 if budget_field == "learning_starts" else 1
            if not lowest <= value <= MAX_INT:
                raise UsageError(
                    f"--task-budget {spec!r}: {key} must be {'>= 0' if lowest == 0 else '> 0'} and at most "
                    f"2^63 - 1, got {value}"
                )
            fields[budget_field] = value
        out[task.id] = fields
    return out


def parse_seeds(seeds: int | None, seed_list: str | None, default: int) -> list[int]:
    """`--seeds N` (0..N-1) or `--seed-list S,S,...`, else the preset's `default` count."""
    if seeds is not None and seed_list is not None:
        raise UsageError("give --seeds N or --seed-list, not both")
    if seeds is not None and seeds > MAX_RUNS:
        raise UsageError(f"--seeds {seeds} plans more runs than one `viac-bench run` takes ({MAX_RUNS:,})")
    if seed_list is not None:
        try:
            out = [int(s) for s in seed_list.split(",") if s.strip()]
        except ValueError as exc:
            raise UsageError(
                f"--seed-list {seed_list!r} must be comma-separated integers, e.g. 0,1,2"
            ) from exc
        if not out:
            raise UsageError("--seed-list is empty; e.g. --seed-list 0,1,2")
        if len(set(out)) != len(out):
            raise UsageError(f"--seed-list {seed_list!r} repeats a seed")
    else:
        n = default if seeds is None else seeds
        if n <= 0:
            raise UsageError(f"--seeds must be > 0, got {n}")
        out = list(range(n))
    bad = [s for s in out if s < 0]
    if bad:
        raise UsageError(f"seeds must be >= 0, got {bad[0]}")
    big = [s for s in out if s > MAX_INT]
    if big:
        raise UsageError(f"seeds must be at most 2^63 - 1 (SQLite's integers), got {big[0]}")
    return out


def check_agents_fit_tasks(plan: Plan) -> None:
    """Refuse an agent that cannot run on a task of the plan: one that learns a team (matd3) on a
    single-agent task. (A single-agent algorithm on a multi-agent task is the centralized controller.)"""
    for agent in plan.agents:
        if not agent.learns_team:
            continue
        for task in plan.tasks:
            if not task.multiagent:
                single = sorted(n for n in registry.agents.names() if not agentspec.parse(n).learns_team)
                raise UsageError(
                    f"{agent.canonical} cannot run on {task.id}: {agent.algorithm} learns a multi-agent team "
                    f"and {task.id} is a single-agent task; there, run a single-agent algorithm "
                    f"({', '.join(single)})"
                )


def check_learning_starts(plan: Plan) -> None:
    """Refuse a run that would never update: random actions for every one of its env steps, then evaluations
    of the untrained policy (no random-policy baseline either: evaluation acts with the policy)."""
    for task in plan.tasks:
        budget = plan.budget_for(task)
        for agent in plan.agents:
            starts, where = plan.learning_starts(task, agent)
            if starts < budget.steps:
                continue
            steps = plan.sets("steps", task) or f"preset {plan.preset}"
            raise UsageError(
                f"{agent.canonical} on {task.id} would never update: learning_starts={starts} ({where}) is "
                f"not below steps={budget.steps} ({steps}); give --learning-starts N with N < {budget.steps} "
                f"(e.g. --learning-starts {max(0, budget.steps // 10)}) or more --steps"
            )
