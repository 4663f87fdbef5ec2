"""The contracts every plugin implements: tasks and suites (here), agents and operators (their issue).

This module is the ground floor: plugins import it, it imports no plugin and no env family. gymnasium
itself is imported only when an env is made, so loading every suite to list its tasks stays cheap.

A suite is registered under the entry-point group ``viac_bench.tasks``; the entry point's value is a
`Suite` (or a zero-argument callable returning one) whose name equals the entry point's name::

    [project.entry-points."viac_bench.tasks"]
    my-suite = "my_package.suite:SUITE"
"""

from __future__ import annotations

import importlib
import importlib.util
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, Literal, Protocol, cast, runtime_checkable

from viac_bench.errors import UnknownNameError, UsageError  # UsageError: re-exported for plugins

if TYPE_CHECKING:
    import gymnasium

    from viac_bench.multiagent import MultiAgentTaskEnv, ParallelEnv

#: The budget presets every suite declares.
PRESETS: tuple[str, ...] = ("paper", "quick", "smoke")

#: The comparison a suite runs when no agents are named: the paper's baselines and its two headline operators.
DEFAULT_AGENTS: tuple[str, ...] = ("td3", "td3+expectile", "td3+bon:n=64", "sac", "sac+expectile")

#: Tags with a meaning to the framework. Others are free-form.
SPARSE, GOAL_CONDITIONED, MULTIAGENT = "sparse", "goal-conditioned", "multiagent"
#: A goal-conditioned task whose episodes terminate exactly when the goal is reached (the mazes with
#: `continuing_task=False`): hindsight relabeling recomputes `terminated` under the new goal (viac_bench.her).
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


EnvBuilder = Callable[["TaskSpec", int], "gymnasium.Env | ParallelEnv"]
"""`builder(spec, seed)`: the upstream env, a gymnasium env or, for a multi-agent task, a PettingZoo
parallel env (`viac_bench.multiagent.ParallelEnv`)."""


@dataclass(frozen=True)
class TaskSpec:
    """One task: how to build it, how long its episodes are, how it is scored.

    `builder(spec, seed)` returns the *upstream* env (heavy imports go inside it, never at module level);
    `make(seed)` wraps it into the standard interface of `viac_bench.envs.TaskEnv`: a flat float32 Box
    observation, actions in [-1, 1], `terminated` and `truncated` kept apart, `info["success"]` when the
    task has success, and a first `reset()` seeded by `seed`.

    A multi-agent task declares its `team_reward` (and carries the `multiagent` tag); its builder returns a
    PettingZoo parallel env, which the spec offers in two forms: `make_multiagent(seed)`, the multi-agent
    task interface (`viac_bench.multiagent.MultiAgentTaskEnv`: per-agent observations and actions, masks
    for agents that leave, the team reward), and `make(seed)`, the same env under one centralized
    controller (`viac_bench.multiagent.CentralizedParallelEnv` in a `TaskEnv`), the single-agent baseline.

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
    `future:k=4`, see `viac_bench.her`); None: off. Only on goal-conditioned tasks."""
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
        if self.her is not None:
            from viac_bench import her

            if GOAL_CONDITIONED not in self.tags:
                raise ValueError(f"task {self.id}: a HER default needs the {GOAL_CONDITIONED!r} tag")
            her.parse(self.her)  # a bad default is the plugin's error, raised when its suite loads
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

    def make(self, seed: int | None, goal_env: bool = False) -> gymnasium.Env:
        """Build the task's env in the standard interface; its first `reset()` is seeded with `seed`.

        `seed=None` (a plain `gymnasium.make` of the task's Gymnasium id) leaves the first reset and the
        spaces unseeded; the builder is then given 0, so what an upstream env fixes at construction
        (Meta-World's 50 goal variations) is the same in every process. `goal_env=True` gives a
        goal-conditioned task in its Dict form (`viac_bench.envs.GoalTaskEnv`) instead of the flat one the
        runner uses. A multi-agent task comes under one centralized controller
        (`viac_bench.multiagent.CentralizedParallelEnv`)."""
        from viac_bench.envs import GoalTaskEnv, TaskEnv

        if goal_env and not self.goal_conditioned:
            raise UsageError(
                f"task {self.id} is not goal-conditioned (no {GOAL_CONDITIONED!r} tag): it has no goal_env "
                "form"
            )
        upstream = self._upstream(seed)
        if self.team_reward is not None:
            from viac_bench.multiagent import CentralizedParallelEnv

            return TaskEnv(CentralizedParallelEnv(upstream, self.team_reward), self, seed)
        return (GoalTaskEnv if goal_env else TaskEnv)(upstream, self, seed)

    def make_multiagent(self, seed: int | None) -> MultiAgentTaskEnv:
        """Build a multi-agent task's env in the multi-agent task interface
        (`viac_bench.multiagent.MultiAgentTaskEnv`); its first `reset()` is seeded with `seed`."""
        if self.team_reward is None:
            raise UsageError(f"task {self.id} is not multi-agent (it declares no team_reward)")
        from viac_bench.multiagent import MultiAgentTaskEnv

        return MultiAgentTaskEnv(self._upstream(seed), self, seed)

    def make_team(self, seed: int | None) -> gymnasium.Env:
        """Build a multi-agent task's env as one gymnasium env for a learner of the whole team
        (`viac_bench.multiagent.TeamEnv`: every agent's observation row and the in-play mask, every agent's
        action row, the team reward); its first `reset()` is seeded with `seed`."""
        from viac_bench.multiagent import TeamEnv

        return TeamEnv(self.make_multiagent(seed), seed)

    def _upstream(self, seed: int | None) -> Any:
        """The builder's env, once the requirements are known to be installed."""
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


# --- agents and operators -------------------------------------------------------------------------
#
# An algorithm (group ``viac_bench.agents``) and an operator (group ``viac_bench.operators``) are registered
# as `AgentPlugin` / `OperatorPlugin` values; `viac_bench.core.agentspec` combines one of each from a spec
# string such as ``td3+bon:n=16`` and builds the agent. torch is imported only by the plugins, never here.

if TYPE_CHECKING:
    import numpy as np
    import torch

    from viac_bench.buffer import Batch


#: Metadata key of a config field added after runs were stored
#: (`field(default=..., metadata={KEY_OMITS_DEFAULT: True})`): at its default value the field is left out of a
#: run's identity (its key and stored config), so runs stored before the field existed keep their keys and are
#: neither rerun nor duplicated. Any other value enters the identity as usual. `viac-bench agent` shows it.
KEY_OMITS_DEFAULT = "viac_bench.key_omits_default"


def check_range(
    owner: str,
    name: str,
    value: float,
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> None:
    """Raise a one-line `UsageError` unless `low <= value <= high` (`<` on an open side).

    For hyperparameter dataclasses' ``__post_init__``, so each range is declared once, next to its field.
    """
    ok = True
    if low is not None:
        ok = ok and (value > low if low_open else value >= low)
    if high is not None:
        ok = ok and (value < high if high_open else value <= high)
    if not ok:
        if low is not None and high is not None:
            rng = f"{'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
            where = f"must lie in {rng}"
        elif low is not None:
            where = f"must be {'>' if low_open else '>='} {low:g}"
        else:
            where = f"must be {'<' if high_open else '<='} {high:g}"
        raise UsageError(f"{owner}: {name}={value!r} is out of range: {name} {where}")


class AgentConfig(Protocol):
    """The hyperparameters the env loop reads from every agent's (frozen dataclass) config. Read-only
    members, so that a frozen dataclass's fields satisfy them."""

    @property
    def gamma(self) -> float:
        """Discount; also used for the Monte-Carlo returns of the overestimation bias."""
        ...

    @property
    def batch_size(self) -> int: ...

    @property
    def buffer_size(self) -> int: ...

    @property
    def learning_starts(self) -> int:
        """Env steps with uniform random actions before the first update."""
        ...

    @property
    def replay_ratio(self) -> float:
        """Gradient updates per env step (fractional or > 1: the paper's compute-matched baseline)."""
        ...


@runtime_checkable
class Agent(Protocol):
    """What the env loop and the contract checks (`viac_bench.testing.check_agent`) use of an agent.

    Observations are flat float32 arrays and actions lie in [-1, 1] (the task interface of viac_bench.envs).

    Optional members (looked up with `getattr`; an agent without them behaves as td3 and sac do; TD7 has all
    of them, viac_bench_agents/td7.py):

    - ``make_replay_buffer(obs_dim, act_dim, capacity, seed, goal_dim) -> ReplayBuffer``: the buffer the env
      loop fills, samples and checkpoints for this agent (e.g. a `viac_bench.prioritized` one, whose
      batches carry their rows so the agent can write priorities back); default: a uniform one.
    - ``defers_updates: bool`` and ``end_episode(episode_return) -> bool``: the loop calls `end_episode` after
      each training episode that began at or after `learning_starts`; an agent that defers updates gets the
      updates the replay ratio owes it only at such an episode end where `end_episode` returned True, all at
      once (TD7's policy checkpoints). Seeds batched on a leading axis cannot defer (their episodes end
      apart).
    - ``evaluation_policy() -> dict``: which policy `act(obs, explore=False)` runs now, for agents that
      evaluate another policy than the one they train (TD7: its checkpoint); stored with each evaluation.
      `q_value` should then be the value estimate that belongs to that policy, so that the overestimation
      bias compares a policy's value estimate with its own return.
    """

    @property
    def config(self) -> AgentConfig:
        """The agent's hyperparameters (read by the env loop)."""
        ...

    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        """One action [act_dim] (float32, in [-1, 1]) for one observation [obs_dim]; `explore` adds the
        algorithm's exploration (TD3: Gaussian noise; SAC: a policy sample), otherwise deterministic."""
        ...

    def update(self, batch: Batch) -> dict[str, float]:
        """One gradient update. Metrics: `critic_loss`, `target_mean` (mean TD target), `bootstrap_mean`
        (mean next-state value the operator proposed), `actor_loss` on updates that step the actor, and
        `alpha` for entropy-regularized agents."""
        ...

    def q_value(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        """The agent's value estimate Q(s, a) [N] for N observations [N, obs_dim] and actions [N, act_dim]."""
        ...

    def state_dict(self) -> dict[str, Any]:
        """Everything a restored agent needs to continue exactly: networks, targets, optimizers, operator
        state, counters and RNG (tensors and plain Python values only: `torch.load(weights_only=True)`)."""
        ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


class ValueModel(Protocol):
    """What an agent offers its operator: the pieces a critic target is built from.

    Shapes: `next_obs` [*lead, B, obs_dim]; n candidate actions [*lead, n, B, act_dim]; critics stacked on
    axis 0 (two for twin-critic agents such as TD3 and SAC, one for a single-critic agent such as the example
    plugin's DDPG): operators reduce that axis with a min, so they work with any number of critics. `*lead`
    is empty for a plain agent and the seed axis [S] for an agent that batches seeds (`supports_seed_axis`;
    the built-in td3 and sac always carry it, S = 1 in an ordinary run): operators read every other axis from
    the right (batch -1, candidates -2 of values and -3 of actions) and never mix the leading ones.
    """

    def target_actions(
        self, next_obs: torch.Tensor, n: int, policy: list[torch.Tensor] | None = None
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """n actions per state from the target policy ([*lead, n, B, act_dim]) and their log-probabilities
        ([*lead, n, B],
        None for deterministic policies). TD3: the target actor plus clipped target noise; SAC: samples of
        the current policy. `policy` replaces the policy's parameters (`pg` passes its improved copy)."""
        ...

    def target_q(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Target critics: [n_critics, *lead] for obs [*lead, obs_dim] and actions [*lead, act_dim]."""
        ...

    def soft_value(self, q: torch.Tensor, logp: torch.Tensor | None) -> torch.Tensor:
        """The bootstrap value of an action from its critic value: q - alpha * logp (SAC) or q (TD3)."""
        ...

    def renoise(self, action: torch.Tensor) -> torch.Tensor:
        """Re-perturb a chosen target action (TD3: fresh clipped target noise; SAC: unchanged)."""
        ...

    def improvement_params(self) -> list[torch.Tensor]:
        """The policy parameters a policy-improvement operator starts from (TD3: target actor; SAC: actor)."""
        ...

    def improvement_optimizer(self) -> torch.optim.Optimizer:
        """The acting actor's optimizer, whose state a policy-improvement operator copies (never steps)."""
        ...

    def improvement_loss(self, policy: list[torch.Tensor], obs: torch.Tensor) -> torch.Tensor:
        """Scalar loss whose descent improves `policy` against the target critic Q1' on states `obs`:
        TD3 -Q1'(s, pi(s)); SAC alpha * log pi(a|s) - Q1'(s, a), a ~ pi(s) reparameterized; TD7 its actor loss
        -mean(Q1', Q2')(s, pi(s))."""
        ...

    # Optional: ``own_critic_loss(td_error) -> Tensor``, the algorithm's own critic loss from TD errors
    # [n_critics, B] where it is not the mean squared error (TD7: LAP's Huber loss). Operators that change
    # only the target (none, bon, pg) use it; without it they take the mean squared error, summed over
    # critics.
    # Optional: ``critic_loss_over_critics: str``, how a loss an operator brings in place of the algorithm's
    # (expectile's) combines the critics' mean losses: "sum" (without it) or "mean" (TD7, whose value-improved
    # variant in the VIAC paper's code averages its expectile loss over both critics).


@runtime_checkable
class Operator(Protocol):
    """The one place where the critic target differs between an algorithm and its value-improved variant.

    An agent's update reads, at one marked place::

        next_value = operator.next_value(model, batch)               # the operator hook
        target = td_target(batch.reward, batch.terminated, gamma, next_value)
        critic_loss = operator.critic_loss(target - q)               # q: [n_critics, B]
    """

    def setup(self, model: ValueModel) -> None:
        """Called once when the agent is built (stateful operators allocate what they keep here)."""
        ...

    def next_value(self, model: ValueModel, batch: Batch) -> torch.Tensor:
        """The bootstrap value of each next state [B] (no gradient flows out of it)."""
        ...

    def critic_loss(self, td_error: torch.Tensor) -> torch.Tensor:
        """Scalar loss from the TD errors (target - prediction) of every critic, [n_critics, B]."""
        ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


@dataclass(frozen=True)
class Deferred:
    """A plugin's builder named by its import path, ``"package.module:Name"``, and imported on its first call.

    With it a plugin's declaration imports none of its learning code: the driver loads every plugin to list,
    parse and check specs and to plan, and that costs seconds of torch import per command when the builder
    is the class itself. The capabilities the driver reads before anything is built are declared here (an
    algorithm whose `build` is its class sets them as class attributes instead):

    - `supports_seed_axis`: built with a list of seeds, it holds them all on a leading axis;
      `seed_axis_note`, where it does not, says why (shown when seeds cannot be batched);
    - `supports_device`: built with a `device=` keyword, it trains on that torch device;
    - `learns_team`: built with a `team=` keyword, it learns a multi-agent task's team.
    """

    target: str
    supports_seed_axis: bool = False
    seed_axis_note: str = ""
    supports_device: bool = False
    learns_team: bool = False

    def __post_init__(self) -> None:
        module, _, name = self.target.partition(":")
        if not module or not name:
            raise UsageError(f"Deferred({self.target!r}): the target is written 'package.module:Name'")

    def load(self) -> Callable[..., Any]:
        """The builder itself (imports its module)."""
        module, _, name = self.target.partition(":")
        return cast(Callable[..., Any], getattr(importlib.import_module(module), name))

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return self.load()(*args, **kwargs)


@dataclass(frozen=True)
class AgentPlugin:
    """What an entry point in group ``viac_bench.agents`` gives: an algorithm, its config and its builder."""

    name: str
    config: type
    """A frozen dataclass of hyperparameters, every field with a default; `__post_init__` checks ranges."""
    build: Callable[..., Agent]
    """`build(obs_dim, act_dim, config, operator, seed)`; the agent calls `operator.setup(agent)`. An
    algorithm that `supports_seed_axis` also takes a list of seeds, and one that runs on other devices a
    `device=` keyword (a torch device string). The class itself, or a `Deferred` naming it (which keeps
    the plugin's declaration free of torch)."""
    description: str


@dataclass(frozen=True)
class OperatorPlugin:
    """What an entry point in group ``viac_bench.operators`` gives: an operator, its config, its builder."""

    name: str
    config: type
    """A frozen dataclass of the operator's options, every field with a default (may have no fields)."""
    build: Callable[[Any], Operator]
    """`build(config)`: the operator class itself, or a `Deferred` naming it."""
    description: str
