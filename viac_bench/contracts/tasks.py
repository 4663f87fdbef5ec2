"""The task contracts: `TaskSpec` (one task: how to build it, how long, how it is scored), `Suite`,
`Budget` and `Normalizer`.

A spec describes a task; it builds nothing itself. `viac_bench.envs.make_env(spec, seed)` wraps the upstream
env the spec's builder returns into the standard task interface. This module imports no env code, so
loading every suite to list its tasks stays cheap.

A suite is registered under the entry-point group ``viac_bench.tasks``; the entry point's value is a
`Suite` (or a zero-argument callable returning one) whose name equals the entry point's name::

    [project.entry-points."viac_bench.tasks"]
    my-suite = "my_package.suite:SUITE"
"""

from __future__ import annotations

import importlib
import importlib.util
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, Literal, Protocol

from viac_bench.contracts.errors import UnknownNameError, UsageError  # UsageError: re-exported for plugins

if TYPE_CHECKING:
    import gymnasium

    from viac_bench.contracts.agents import AgentConfig

#: The budget presets every suite declares.
PRESETS: tuple[str, ...] = ("paper", "quick", "smoke")

#: The comparison a suite runs when no agents are named: the paper's baselines and its two headline operators.
DEFAULT_AGENTS: tuple[str, ...] = ("td3", "td3+expectile", "td3+bon:n=64", "sac", "sac+expectile")

#: Tags with a meaning to the framework. Others are free-form.
SPARSE, GOAL_CONDITIONED, MULTIAGENT = "sparse", "goal-conditioned", "multiagent"
#: A goal-conditioned task whose episodes terminate exactly when the goal is reached (the mazes with
#: `continuing_task=False`): hindsight relabeling recomputes `terminated` under the new goal
#: (viac_bench.learning.her).
TERMINATES_ON_SUCCESS = "terminates-on-success"

Metric = Literal["return", "success"]
#: How a multi-agent task's team reward reduces its agents' rewards at each step (`TaskSpec.team_reward`).
TeamReward = Literal["sum", "mean"]
TEAM_REWARDS: tuple[str, ...] = ("sum", "mean")

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
_FAMILY = re.compile(r"^[a-z0-9][a-z0-9_-]*$")


def _frozen(mapping: Mapping[str, Any] | None) -> Mapping[str, Any]:
    return MappingProxyType(dict(mapping or {}))


@dataclass(frozen=True)
class Normalizer:
    """An affine map of a task's score so that `low` -> 0 and `high` -> 1.

    Fixed per task, so a leaderboard's normalized score does not move when an agent is added (the paper's
    own normalization, min-max over the agents in the table, does). `source` says where the numbers come from.
    """

    low: float
    high: float
    source: str

    def __post_init__(self) -> None:
        if not self.high > self.low:
            raise ValueError(f"normalizer needs high > low, got low={self.low} high={self.high}")

    def __call__(self, score: float) -> float:
        return (score - self.low) / (self.high - self.low)


#: Success-rate tasks: the score already lies in [0, 1].
SUCCESS_RATE = Normalizer(0.0, 1.0, "success rate, in [0, 1] by definition")


@dataclass(frozen=True)
class Budget:
    """How long one run trains and how it is evaluated."""

    steps: int
    """Environment steps of training."""
    eval_every: int
    """Evaluate the deterministic policy every this many env steps (and once at the end)."""
    eval_episodes: int
    """Episodes per evaluation, on an env separate from the training env."""
    seeds: int
    """How many seeds the preset runs (0 .. seeds-1 unless told otherwise)."""
    learning_starts: int | None = None
    """Random-action steps before the first update; None keeps the agent's own default."""

    def __post_init__(self) -> None:
        for name in ("steps", "eval_every", "eval_episodes", "seeds"):
            if getattr(self, name) <= 0:
                raise ValueError(f"Budget.{name} must be > 0, got {getattr(self, name)}")
        if self.learning_starts is not None and self.learning_starts < 0:
            raise ValueError(f"Budget.learning_starts must be >= 0, got {self.learning_starts}")

    def learning_starts_for(self, config: AgentConfig) -> int:
        """The random-action steps of a run of an agent with `config`: the budget's where it sets them
        (`--learning-starts`, a preset), else the agent's own."""
        return self.learning_starts_source(config)[0]

    def learning_starts_source(self, config: AgentConfig) -> tuple[int, Literal["budget", "agent"]]:
        """`learning_starts_for(config)` and which of the two gave it: the one statement of that rule, so
        that a message naming where a run's value came from cannot disagree with the value."""
        if self.learning_starts is None:
            return config.learning_starts, "agent"
        return self.learning_starts, "budget"


class ParallelEnv(Protocol):
    """What the interface uses of a PettingZoo parallel env (`pettingzoo.ParallelEnv`), without importing
    PettingZoo: a multi-agent task's builder returns one."""

    possible_agents: Sequence[str]
    agents: Sequence[str]

    def observation_space(self, agent: str) -> Any: ...

    def action_space(self, agent: str) -> Any: ...

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, Any]: ...

    def step(self, actions: dict[str, Any]) -> tuple[Any, Any, Any, Any, Any]: ...

    def close(self) -> None: ...


EnvBuilder = Callable[["TaskSpec", int], "gymnasium.Env | ParallelEnv"]
"""`builder(spec, seed)`: the upstream env, a gymnasium env or, for a multi-agent task, a PettingZoo
parallel env (`ParallelEnv`)."""


@dataclass(frozen=True)
class TaskSpec:
    """One task: how to build it, how long its episodes are, how it is scored.

    `builder(spec, seed)` returns the *upstream* env (heavy imports go inside it, never at module level);
    `make(seed)` wraps it into the standard interface of `viac_bench.envs.TaskEnv`: a flat float32 Box
    observation, actions in [-1, 1], `terminated` and `truncated` kept apart, `info["success"]` when the
    task has success, and a first `reset()` seeded by `seed`.

    A multi-agent task declares its `team_reward` (and carries the `multiagent` tag); its builder returns a
    PettingZoo parallel env, which the spec offers in two forms: `make_multiagent(seed)`, the multi-agent
    task interface (`viac_bench.envs.multiagent.MultiAgentTaskEnv`: per-agent observations and actions, masks
    for agents that leave, the team reward), and `make(seed)`, the same env under one centralized
    controller (`viac_bench.envs.multiagent.CentralizedParallelEnv` in a `TaskEnv`), the single-agent
    baseline.

    The id is `family/name-vN`. N is this spec's version: bump it whenever a change to the spec (kwargs,
    wrapping, horizon, success) could change results, so stored results never mix two meanings of one id.
    """

    family: str
    """The id's prefix: the upstream family (`dmc`, `robotics`, `metaworld`, `mujoco`, `classic`, ...)."""
    name: str
    """Short name, unique inside a suite: `cheetah-run`, `FetchPush`, `reach`."""
    version: int
    upstream_id: str
    """The upstream env id, e.g. `dm_control/cheetah-run-v0` or `FetchPush-v4`."""
    builder: EnvBuilder
    horizon: int
    """Steps after which an episode is truncated (time limit)."""
    normalizer: Normalizer
    kwargs: Mapping[str, Any] = field(default_factory=dict)
    """Keyword arguments the builder passes upstream (e.g. `continuing_task=False`)."""
    success_key: str | None = None
    """The upstream info key that signals success (`is_success`, `success`); None if the task has none."""
    metric: Metric = "return"
    """What the leaderboard scores: the episode return, or the success rate (success at any step)."""
    tags: frozenset[str] = frozenset()
    requires: tuple[str, ...] = ()
    """Import names that `make` needs (checked without importing them, for `viac-bench list`)."""
    install: str = ""
    """What to install when a requirement is missing, e.g. `pip install 'viac-bench-tasks[dmc]'`."""
    budgets: Mapping[str, Budget] = field(default_factory=dict)
    """Per-task overrides of the suite's presets (e.g. a task whose literature budget differs)."""
    description: str = ""
    her: str | None = None
    """Hindsight relabeling `viac-bench run` uses on this task unless `--her` says otherwise (e.g.
    `future:k=4`, see `viac_bench.learning.her`); None: off. Only on goal-conditioned tasks."""
    team_reward: TeamReward | None = None
    """A multi-agent task (its builder returns a PettingZoo parallel env; it carries the `multiagent` tag):
    the team reward of a step is the `sum` or the `mean` of the rewards of the agents that acted in it.
    None: a single-agent task."""

    def __post_init__(self) -> None:
        if not _FAMILY.match(self.family):
            raise ValueError(f"task family {self.family!r} must be lower-case letters, digits, '-' or '_'")
        if not _NAME.match(self.name) or re.search(r"-v\d+$", self.name):
            raise ValueError(f"task name {self.name!r} must be a plain name without a -vN suffix")
        if self.version < 1:
            raise ValueError(f"task version must be >= 1, got {self.version}")
        if self.horizon < 1:
            raise ValueError(f"task horizon must be >= 1, got {self.horizon}")
        if self.metric == "success" and self.success_key is None:
            raise ValueError(f"task {self.id}: metric 'success' needs a success_key")
        if self.metric not in ("return", "success"):
            raise ValueError(f"task {self.id}: metric must be 'return' or 'success', got {self.metric!r}")
        object.__setattr__(self, "kwargs", _frozen(self.kwargs))
        object.__setattr__(self, "budgets", _frozen(self.budgets))
        object.__setattr__(self, "tags", frozenset(self.tags))
        if self.her is not None and GOAL_CONDITIONED not in self.tags:
            raise ValueError(f"task {self.id}: a HER default needs the {GOAL_CONDITIONED!r} tag")
        unknown = set(self.budgets) - set(PRESETS)
        if unknown:
            raise ValueError(
                f"task {self.id}: unknown presets {sorted(unknown)}; valid: {', '.join(PRESETS)}"
            )
        if self.team_reward is not None:
            if self.team_reward not in TEAM_REWARDS:
                raise ValueError(
                    f"task {self.id}: team_reward must be one of {', '.join(TEAM_REWARDS)}, "
                    f"got {self.team_reward!r}"
                )
            if MULTIAGENT not in self.tags:
                raise ValueError(
                    f"task {self.id}: a multi-agent task (team_reward) needs the {MULTIAGENT!r} tag"
                )
            if self.success_key is not None or GOAL_CONDITIONED in self.tags:
                raise ValueError(f"task {self.id}: a multi-agent task has no success key and no goals")

    def __hash__(self) -> int:
        return hash((self.id, self.upstream_id))

    def __reduce__(self) -> tuple[Any, ...]:
        # MappingProxyType does not pickle; workers (process pool, Ray) receive specs by value.
        return (_rebuild_task, (self._fields(),))

    def _fields(self) -> dict[str, Any]:
        out = {f: getattr(self, f) for f in self.__dataclass_fields__}
        out["kwargs"], out["budgets"] = dict(self.kwargs), dict(self.budgets)
        return out

    @property
    def id(self) -> str:
        return f"{self.family}/{self.name}-v{self.version}"

    @property
    def has_success(self) -> bool:
        return self.success_key is not None

    @property
    def multiagent(self) -> bool:
        """A multi-agent task: it declares a `team_reward` and has the `make_multiagent` form."""
        return self.team_reward is not None

    @property
    def goal_conditioned(self) -> bool:
        return GOAL_CONDITIONED in self.tags

    @property
    def terminates_on_success(self) -> bool:
        """A relabeled transition is terminal when it reaches its goal (`TERMINATES_ON_SUCCESS` tag)."""
        return TERMINATES_ON_SUCCESS in self.tags

    def missing_requirements(self) -> list[str]:
        """The import names in `requires` that are not installed (found without importing them)."""
        return [m for m in self.requires if importlib.util.find_spec(m.split(".")[0]) is None]

    def upstream(self, seed: int | None) -> Any:
        """The builder's env (upstream, unwrapped), once the requirements are known to be installed;
        `seed=None` builds it with 0."""
        missing = self.missing_requirements()
        if missing:
            hint = f"; install: {self.install}" if self.install else ""
            raise UsageError(f"task {self.id} needs {', '.join(missing)}, which is not installed{hint}")
        return self.builder(self, 0 if seed is None else seed)


def _rebuild_task(fields: dict[str, Any]) -> TaskSpec:
    return TaskSpec(**fields)


@dataclass(frozen=True)
class Suite:
    """A named set of tasks with budget presets and a default comparison of agents."""

    name: str
    description: str
    tasks: tuple[TaskSpec, ...]
    presets: Mapping[str, Budget]
    """`paper`, `quick` and `smoke` at least; tasks may override them (`TaskSpec.budgets`)."""
    presets_source: str
    """Where the `paper` budgets come from (paper, code, or 'chosen here' with the reason)."""
    default_agents: tuple[str, ...] = DEFAULT_AGENTS
    default_preset: str = "paper"
    tags: frozenset[str] = frozenset()
    preset_agents: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    """Comparisons of single presets, in place of `default_agents` for them (`comparison(preset)`): e.g.
    `dmc`'s `paper` preset runs the variants of the paper's public code that produced its tables."""

    def __post_init__(self) -> None:
        if not _NAME.match(self.name):
            raise ValueError(f"suite name {self.name!r} must be letters, digits, '-', '_' or '.'")
        object.__setattr__(self, "tasks", tuple(self.tasks))
        object.__setattr__(self, "presets", _frozen(self.presets))
        comparisons = {k: tuple(v) for k, v in self.preset_agents.items()}
        object.__setattr__(self, "preset_agents", _frozen(comparisons))
        missing = [p for p in PRESETS if p not in self.presets]
        if missing:
            raise ValueError(f"suite {self.name!r} lacks the presets {missing}")
        if self.default_preset not in self.presets:
            raise ValueError(f"suite {self.name!r}: default preset {self.default_preset!r} is not declared")
        undeclared = sorted(set(self.preset_agents) - set(self.presets))
        if undeclared:
            raise ValueError(f"suite {self.name!r}: preset_agents names undeclared presets {undeclared}")
        names = [t.name for t in self.tasks]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise ValueError(f"suite {self.name!r} has two tasks named {dupes}")
        if not self.tasks:
            raise ValueError(f"suite {self.name!r} has no tasks")

    def __hash__(self) -> int:
        return hash(self.name)

    def __reduce__(self) -> tuple[Any, ...]:
        fields = {f: getattr(self, f) for f in self.__dataclass_fields__}
        fields["presets"], fields["preset_agents"] = dict(self.presets), dict(self.preset_agents)
        return (_rebuild_suite, (fields,))

    def task(self, name: str) -> TaskSpec:
        """A task by its full id, its short name, `name-vN`, or its upstream env id."""
        for t in self.tasks:
            if name in (t.id, t.name, f"{t.name}-v{t.version}", t.upstream_id):
                return t
        raise UnknownNameError("task", name, [t.name for t in self.tasks], where=f"in suite {self.name!r}")

    def comparison(self, preset: str) -> tuple[str, ...]:
        """The agents `viac-bench run` compares under `preset` when none are named."""
        return tuple(self.preset_agents.get(preset, self.default_agents))

    def budget(self, preset: str, task: TaskSpec | str | None = None) -> Budget:
        """The budget of `preset` for `task` (its own override when it has one)."""
        if preset not in self.presets:
            raise UnknownNameError("preset", preset, self.presets)
        if task is not None:
            spec = self.task(task) if isinstance(task, str) else task
            if preset in spec.budgets:
                return spec.budgets[preset]
        return self.presets[preset]


def _rebuild_suite(fields: dict[str, Any]) -> Suite:
    return Suite(**fields)
