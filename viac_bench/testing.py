"""Conformance checks a plugin author runs on their own tasks, agents and operators, and the helpers their
tests need (so a plugin's tests import nothing of viac-bench beyond this module and `viac_bench.contracts`).

    from viac_bench.testing import check_task, check_agent, check_operator, names, registered
    from viac_bench.testing import check_multiagent_task
    check_task(MY_SUITE.task("my-task"))
    check_multiagent_task(MY_SUITE.task("my-team-task"))  # a multi-agent task's own interface, too
    check_agent("my-algo+expectile")     # any registered algorithm, any operator
    check_operator("my-operator")        # with every registered algorithm
    with registered(MY_VARIANT):         # an AgentPlugin, OperatorPlugin or Suite, not installed
        check_agent(f"{MY_VARIANT.name}+bon:n=4")
    names("operators")                   # what is registered, e.g. to parametrize a test over it

Each check raises `ConformanceError` listing every broken promise it found, not only the first.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, Literal

import numpy as np

from viac_bench.contracts import AgentPlugin, OperatorPlugin, Suite, TaskSpec
from viac_bench.envs import make_env, make_multiagent_env
from viac_bench.envs.multiagent import Team, split_team_obs, team_act_dim, team_obs_dim

Kind = Literal["suites", "agents", "operators"]


def names(kind: Kind) -> list[str]:
    """The names registered in `kind` (installed entry points and names registered in this process)."""
    return sorted(_registry(kind).names())


@contextmanager
def registered(plugin: AgentPlugin | OperatorPlugin | Suite, package: str = "tests") -> Iterator[str]:
    """Register `plugin` under its own `name` for the `with` block, as an installed entry point would, and
    drop it afterwards: a plugin's tests check a variant (or the whole plugin) without installing it::

        with registered(AgentPlugin("mini-noisy", MiniConfig, NoisyMini, "a variant")) as name:
            check_agent(f"{name}+expectile")

    `package` is the provider `viac-bench list` would show. A name already registered is an error
    (`viac_bench.contracts.errors.DuplicateNameError`), as is what the entry point of its kind could not
    give."""
    kind: Kind = (
        "suites"
        if isinstance(plugin, Suite)
        else "agents"
        if isinstance(plugin, AgentPlugin)
        else ("operators")
    )
    reg = _registry(kind)
    reg.register(plugin.name, plugin, package)
    try:
        yield plugin.name
    finally:
        reg.unregister(plugin.name)


def build_agent(spec: str, obs_dim: int, act_dim: int, seed: int = 0, team: Team | None = None) -> Any:
    """The agent of spec string `spec` (`td3+bon:n=4`) for [obs_dim] observations and [act_dim] actions, built
    as `viac-bench run` builds it (a `viac_bench.contracts.Agent`). An algorithm that learns a team (matd3) is
    built
    on `team`, by default a team of one agent whose `TeamEnv` arrays have these sizes (an observation of
    obs_dim - 1 entries and the in-play flag, an action of act_dim), so a check written for single-agent
    agents runs on it unchanged."""
    from viac_bench.core import agentspec

    parsed = agentspec.parse(spec)
    if parsed.learns_team and team is None:
        if obs_dim < 2:
            raise ValueError(
                f"a team learner's observation holds an in-play flag: obs_dim must be >= 2, got {obs_dim}"
            )
        team = Team(("agent_0",), (obs_dim - 1,), (act_dim,), "sum")
    return parsed.build(obs_dim, act_dim, seed, team=team)


#: The team an algorithm that learns a team is checked on when none is given: two agents whose sizes differ
#: (so padding is exercised), summed rewards.
TEST_TEAM = Team(("agent_0", "agent_1"), (3, 4), (2, 1), "sum")


def _team_of(parsed: Any, team: Team | None, obs_dim: int, act_dim: int) -> tuple[Team | None, int, int]:
    """The team to check `parsed` on and the sizes of its `TeamEnv` arrays; (None, obs_dim, act_dim) for an
    algorithm that does not learn a team."""
    if not parsed.learns_team:
        return None, obs_dim, act_dim
    team = TEST_TEAM if team is None else team
    return team, team_obs_dim(team), team_act_dim(team)


def _team_kwargs(team: Team | None) -> dict[str, Any]:
    return {} if team is None else {"team": team}


def _registry(kind: Kind) -> Any:
    from viac_bench.core import registry

    regs = {"suites": registry.suites, "agents": registry.agents, "operators": registry.operators}
    if kind not in regs:
        raise ValueError(f"unknown kind {kind!r}; valid: {', '.join(regs)}")
    return regs[kind]


class ConformanceError(AssertionError):
    """A task, agent or operator breaks the contract; the message lists each problem on its own line."""


def _expecter(problems: list[str]) -> Callable[[bool, str], None]:
    """`expect(cond, msg)`: note `msg` among `problems` where `cond` is false, so a check goes on past a
    broken promise and reports every one it finds."""

    def expect(cond: bool, msg: str) -> None:
        if not cond:
            problems.append(msg)

    return expect


def _rollout(spec: TaskSpec, seed: int, steps: int) -> tuple[list[np.ndarray], Any]:
    """`steps` observations under a fixed action sequence (resetting at episode ends), and the env."""
    env = make_env(spec, seed)
    rng = np.random.default_rng(12345)  # the same actions for every seed: only the env's seed differs
    obs, _ = env.reset()
    out = [obs]
    for _ in range(steps - 1):
        obs, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, env.action_space.shape))
        if terminated or truncated:
            obs, _ = env.reset()
        out.append(obs)
    return out, env


def _same(a: list[np.ndarray], b: list[np.ndarray]) -> bool:
    """Two rollouts saw equal observations at every step."""
    return all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


def check_task(
    spec: TaskSpec, seed: int = 0, steps: int = 50, compare: int = 20, horizon: bool = True
) -> None:
    """Check that `make_env(spec, seed)` keeps every promise of the task interface (viac_bench.envs).

    Makes the env, resets it, takes `steps` random steps (including the action bounds -1 and +1), checks
    spaces, dtypes, finiteness, success and goal information; then checks reproducibility (the same seed gives
    the same first `compare` observations under the same actions, another seed differs) and, with `horizon`,
    that one episode of the upstream env ends no later than the declared horizon and by truncation exactly
    at it (the task interface enforces the horizon itself; this checks that the declaration is upstream's).
    """
    problems: list[str] = []
    try:
        _check_task(spec, seed, steps, compare, horizon, problems)
    except Exception as exc:  # noqa: BLE001 - a crash is one more broken promise, reported with the others
        problems.append(f"raised {type(exc).__name__}: {exc}")
    if problems:
        raise ConformanceError(f"task {spec.id} breaks the task interface:\n  " + "\n  ".join(problems))


def _check_task(
    spec: TaskSpec, seed: int, steps: int, compare: int, horizon: bool, problems: list[str]
) -> None:
    import gymnasium as gym

    expect = _expecter(problems)

    env = make_env(spec, seed)
    obs_space, act_space = env.observation_space, env.action_space
    expect(
        isinstance(obs_space, gym.spaces.Box) and obs_space.dtype == np.float32 and len(obs_space.shape) == 1,
        f"observation space must be a flat float32 Box, got {obs_space}",
    )
    expect(
        isinstance(act_space, gym.spaces.Box)
        and len(act_space.shape) == 1
        and bool(np.all(act_space.low == -1.0))
        and bool(np.all(act_space.high == 1.0)),
        f"action space must be Box(-1, 1) of one axis, got {act_space}",
    )

    out_of_bounds: list[str] = []  # where an observation first left its declared bounds

    def check_obs(obs: Any, where: str) -> None:
        ok = isinstance(obs, np.ndarray) and obs.dtype == np.float32 and obs.shape == obs_space.shape
        expect(
            ok,
            f"{where}: observation must be float32 {obs_space.shape}, got {type(obs).__name__} "
            f"{getattr(obs, 'dtype', '')} {getattr(obs, 'shape', '')}",
        )
        if ok:
            expect(bool(np.all(np.isfinite(obs))), f"{where}: observation has non-finite values")
            if isinstance(obs_space, gym.spaces.Box) and not out_of_bounds:  # the first one found is enough
                outside = np.flatnonzero(
                    (obs < obs_space.low) | (obs > obs_space.high)
                )  # NaN: reported above
                if outside.size:
                    out_of_bounds.append(where)
                    i = int(outside[0])
                    expect(
                        False,
                        f"{where}: observation[{i}] = {float(obs[i])!r} lies outside its declared bounds "
                        f"[{float(obs_space.low[i])!r}, {float(obs_space.high[i])!r}]"
                        + (f" ({outside.size - 1} more entries outside)" if outside.size > 1 else ""),
                    )

    def check_info(info: dict[str, Any], where: str) -> None:
        if spec.has_success:
            expect(
                isinstance(info.get("success"), bool),
                f"{where}: info['success'] must be a bool, got {info.get('success')!r}",
            )
        if spec.goal_conditioned:
            for key in ("achieved_goal", "desired_goal"):
                expect(isinstance(info.get(key), np.ndarray), f"{where}: info[{key!r}] missing")

    obs, info = env.reset()
    check_obs(obs, "reset")
    check_info(info, "reset")
    if spec.goal_conditioned:
        gs = getattr(env, "goal_slice", None)
        expect(gs is not None, "goal-conditioned task without a goal_slice")
        if gs is not None and "desired_goal" in info:
            expect(np.array_equal(obs[gs], info["desired_goal"]), "obs[goal_slice] differs from desired_goal")

    rng = np.random.default_rng(seed)
    shape = act_space.shape
    assert shape is not None  # a Box, checked above
    actions = [-np.ones(shape), np.ones(shape)] + [rng.uniform(-1, 1, shape) for _ in range(steps - 2)]
    for i, action in enumerate(actions):
        obs, reward, terminated, truncated, info = env.step(action.astype(np.float32))
        where = f"step {i}"
        check_obs(obs, where)
        check_info(info, where)
        expect(isinstance(reward, float) and np.isfinite(reward), f"{where}: reward must be a finite float")
        expect(
            isinstance(terminated, bool) and isinstance(truncated, bool),
            f"{where}: terminated and truncated must be bools",
        )
        if spec.goal_conditioned and "achieved_goal" in info:
            goal_env: Any = env  # a goal-conditioned task's env has goal_reward (viac_bench.envs)
            r = goal_env.goal_reward(info["achieved_goal"], info["desired_goal"], info)
            expect(
                bool(np.isclose(float(r), float(reward))),
                f"{where}: goal_reward gives {float(r)}, step gave {reward}",
            )
        if terminated or truncated:
            obs, info = env.reset()
            check_obs(obs, f"reset after {where}")
    env.close()

    first, env_a = _rollout(spec, seed, compare)
    again, env_b = _rollout(spec, seed, compare)
    other, env_c = _rollout(spec, seed + 1, compare)
    for e in (env_b, env_c):
        e.close()
    expect(
        _same(first, again), f"seed {seed} twice gave different observations within the first {compare} steps"
    )
    expect(
        not _same(first, other), f"seeds {seed} and {seed + 1} gave identical first {compare} observations"
    )

    if horizon:
        # The upstream env's own episode (the task interface cuts every episode at the declared horizon, so
        # only upstream can tell whether the declaration matches it), in a new episode of an env already made
        # (a make costs seconds on Meta-World), under the midpoint of upstream's action bounds.
        upstream: Any = env_a.env  # TaskEnv's upstream env (viac_bench.envs)
        upstream.reset()
        t, terminated, truncated = 0, False, False
        space = upstream.action_space
        middle = ((np.asarray(space.low, np.float64) + space.high) / 2).astype(space.dtype)
        while not (terminated or truncated) and t <= spec.horizon:
            _, _, terminated, truncated, _ = upstream.step(middle)
            t += 1
        expect(terminated or truncated, f"no episode end within the declared horizon {spec.horizon}")
        if truncated and not terminated:
            expect(t == spec.horizon, f"truncated at step {t}, but the declared horizon is {spec.horizon}")
    env_a.close()


def _multiagent_rollout(env: Any, steps: int, seed: int | None = None) -> list[np.ndarray]:
    """`steps` joint observations of `env` (PettingZoo's dict API, every agent in agent order, zeros for
    one that has left) under a fixed action sequence, resetting at episode ends; the first reset with
    `seed` (None: the seed the env was made with)."""
    rng = np.random.default_rng(12345)  # the same actions for every seed: only the env's seed differs

    def joint(obs: dict[str, np.ndarray]) -> np.ndarray:
        sizes = env.team.obs_dims
        return np.concatenate(
            [obs.get(a, np.zeros(n, np.float32)) for a, n in zip(env.possible_agents, sizes, strict=True)]
        )

    obs, _ = env.reset(seed=seed)
    out = [joint(obs)]
    for _ in range(steps - 1):
        actions = {a: rng.uniform(-1, 1, env.action_space(a).shape) for a in env.agents}
        obs, _, _, _, _ = env.step(actions)
        if not env.agents:
            obs, _ = env.reset()
        out.append(joint(obs))
    return out


def check_multiagent_task(
    spec: TaskSpec, seed: int = 0, steps: int = 50, compare: int = 20, horizon: bool = True
) -> None:
    """Check that `make_multiagent_env(spec, seed)` keeps every promise of the multi-agent task interface
    (viac_bench.envs.multiagent).

    Makes the env, resets it, takes `steps` steps through the learner's arrays (including the action bounds
    -1 and +1, and NaN in the rows of agents that have left, which must be ignored), checks the agent list,
    every agent's spaces, dtypes, shapes and padding, the masks (an agent acts while it is in the episode,
    leaves when it terminates or is truncated, never comes back within an episode, and holds zeros once
    gone), the team reward against the declared reduction of the per-agent rewards, the per-agent and team
    returns, and the episode's end; then PettingZoo's dict API (keys, types); then reproducibility (the same
    seed gives the same first `compare` observations under the same actions, from a fresh env and from a
    reset with that seed after those steps, and another seed differs) and, with `horizon`, that one episode
    ends no later than the declared horizon and, when truncated, exactly at it.
    """
    problems: list[str] = []
    try:
        if not spec.multiagent:
            problems.append("is not multi-agent: it declares no team_reward")
        else:
            _check_multiagent_task(spec, seed, steps, compare, horizon, problems)
    except Exception as exc:  # noqa: BLE001 - a crash is one more broken promise, reported with the others
        problems.append(f"raised {type(exc).__name__}: {exc}")
    if problems:
        raise ConformanceError(
            f"task {spec.id} breaks the multi-agent task interface:\n  " + "\n  ".join(problems)
        )


def _check_multiagent_task(
    spec: TaskSpec, seed: int, steps: int, compare: int, horizon: bool, problems: list[str]
) -> None:
    import gymnasium as gym

    expect = _expecter(problems)

    env = make_multiagent_env(spec, seed)
    team = env.team
    agents = tuple(env.possible_agents)
    expect(len(agents) >= 1 and len(set(agents)) == len(agents), f"agent list must be unique, got {agents}")
    expect(team.agents == agents, f"team agents {team.agents} differ from possible_agents {agents}")
    expect(
        team.team_reward == spec.team_reward, f"team reward {team.team_reward}, declared {spec.team_reward}"
    )
    for i, a in enumerate(agents):
        o, s = env.observation_space(a), env.action_space(a)
        expect(
            isinstance(o, gym.spaces.Box) and o.dtype == np.float32 and o.shape == (team.obs_dims[i],),
            f"agent {a}: observation space must be a flat float32 Box of {team.obs_dims[i]}, got {o}",
        )
        expect(
            isinstance(s, gym.spaces.Box)
            and s.shape == (team.act_dims[i],)
            and bool(np.all(s.low == -1.0))
            and bool(np.all(s.high == 1.0)),
            f"agent {a}: action space must be Box(-1, 1) of {team.act_dims[i]}, got {s}",
        )
    n, obs_dim, act_dim = team.n_agents, team.obs_dim, team.act_dim
    own = np.arange(obs_dim)[None, :] < np.asarray(team.obs_dims)[:, None]  # [n, obs_dim]: not padding

    def check_arrays(step: Any, where: str) -> bool:
        obs = step.obs
        ok = isinstance(obs, np.ndarray) and obs.dtype == np.float32 and obs.shape == (n, obs_dim)
        expect(ok, f"{where}: obs must be float32 {(n, obs_dim)}, got {getattr(obs, 'shape', type(obs))}")
        if not ok:
            return False
        expect(bool(np.all(np.isfinite(obs))), f"{where}: observations have non-finite values")
        expect(not obs[~own].any(), f"{where}: padding past an agent's observation size is not zero")
        gone = ~step.acted
        expect(not obs[gone].any(), f"{where}: an agent that did not act has a non-zero observation row")
        expect(
            step.joint_obs.shape == (team.joint_obs_dim,)
            and np.array_equal(
                step.joint_obs, np.concatenate([obs[i, :d] for i, d in enumerate(team.obs_dims)])
            ),
            f"{where}: joint_obs is not every agent's observation concatenated in agent order",
        )
        for name in ("acted", "alive", "terminations", "truncations"):
            arr = getattr(step, name)
            expect(arr.dtype == bool and arr.shape == (n,), f"{where}: {name} must be bool [{n}]")
        expect(not (step.alive & gone).any(), f"{where}: an agent that did not act is alive (came back)")
        expect(
            sorted(np.asarray(agents)[step.alive]) == sorted(env.agents),
            f"{where}: alive mask {step.alive} differs from agents {env.agents}",
        )
        expect(
            isinstance(step.terminated, bool) and isinstance(step.truncated, bool),
            f"{where}: the team's terminated and truncated must be bools",
        )
        expect(
            not (step.terminated and step.truncated), f"{where}: the team is both terminated and truncated"
        )
        return True

    first = env.reset_arrays()
    check_arrays(first, "reset")
    expect(bool(first.acted.all()), f"reset: not every agent is in the episode ({first.alive})")
    alive = first.alive
    expect(env.episode_return == 0.0 and not env.agent_returns.any(), "reset: returns are not zeroed")

    rng = np.random.default_rng(seed)
    actions = [-np.ones((n, act_dim)), np.ones((n, act_dim))]
    actions += [rng.uniform(-1, 1, (n, act_dim)) for _ in range(steps - 2)]
    team_return, agent_returns = 0.0, np.zeros(n)
    for i, action in enumerate(actions):
        action = action.astype(np.float32)
        action[~alive] = np.nan  # an agent that has left gets garbage, which must never reach upstream
        step = env.step_arrays(action)
        where = f"step {i}"
        if not check_arrays(step, where):
            break
        expect(np.array_equal(step.acted, alive), f"{where}: acted {step.acted}, but alive before: {alive}")
        r = step.rewards
        expect(r.shape == (n,) and bool(np.all(np.isfinite(r))), f"{where}: rewards must be finite [{n}]")
        expect(not r[~step.acted].any(), f"{where}: an agent that did not act has a reward")
        acted_r = r[step.acted]
        want = float(acted_r.sum() if spec.team_reward == "sum" else acted_r.mean()) if acted_r.size else 0.0
        expect(
            isinstance(step.reward, float) and bool(np.isclose(step.reward, want)),
            f"{where}: team reward {step.reward}, the {spec.team_reward} of the agents' rewards is {want}",
        )
        flags = step.terminations | step.truncations
        expect(not flags[~step.acted].any(), f"{where}: an agent that did not act has a flag set")
        expect(not (flags & step.alive).any(), f"{where}: an agent that terminated or was truncated is alive")
        over = not step.alive.any()
        expect(
            (step.terminated or step.truncated) == over,
            f"{where}: the team's end (terminated {step.terminated}, truncated {step.truncated}) "
            f"disagrees with no agent left ({over})",
        )
        if over:
            expect(
                step.terminated == bool(step.terminations[step.acted].all()),
                f"{where}: team terminated={step.terminated}, agents' terminations {step.terminations}",
            )
        team_return += step.reward
        agent_returns += r
        expect(bool(np.isclose(env.episode_return, team_return)), f"{where}: episode_return is not the sum")
        expect(bool(np.allclose(env.agent_returns, agent_returns)), f"{where}: agent_returns is not the sum")
        alive = step.alive
        if over:
            again = env.reset_arrays()
            check_arrays(again, f"reset after {where}")
            alive, team_return, agent_returns = again.alive, 0.0, np.zeros(n)

    # PettingZoo's dict API: keys of the agents that acted, float32 observations, float rewards, bool flags
    obs, infos = env.reset()
    expect(set(obs) == set(env.agents) and set(infos) <= set(agents), "reset: dicts are not keyed by agents")
    before = list(env.agents)
    d_obs, d_rewards, d_terms, d_truncs, _ = env.step(
        {a: np.zeros(env.action_space(a).shape, np.float32) for a in before}
    )
    dicts: dict[str, dict[str, Any]] = {
        "observations": d_obs,
        "rewards": d_rewards,
        "terminations": d_terms,
        "truncations": d_truncs,
    }
    for name, d in dicts.items():
        expect(set(d) == set(before), f"dict step: {name} keyed by {sorted(d)}, acted: {sorted(before)}")
    for a, x in d_obs.items():
        j = agents.index(a)
        expect(
            isinstance(x, np.ndarray) and x.dtype == np.float32 and x.shape == (team.obs_dims[j],),
            f"dict step: agent {a}'s observation must be float32 ({team.obs_dims[j]},)",
        )
    expect(all(isinstance(v, float) for v in d_rewards.values()), "dict step: rewards must be floats")
    flags_ok = all(isinstance(v, bool) for d in (d_terms, d_truncs) for v in d.values())
    expect(flags_ok, "dict step: flags must be bools")
    env.close()

    env_a, env_b, env_c = (make_multiagent_env(spec, s) for s in (seed, seed, seed + 1))
    fresh, twice, other = (_multiagent_rollout(e, compare) for e in (env_a, env_b, env_c))
    reseeded = _multiagent_rollout(env_a, compare, seed=seed)
    for e in (env_a, env_b, env_c):
        e.close()
    expect(
        _same(fresh, twice), f"seed {seed} twice gave different observations within the first {compare} steps"
    )
    expect(
        _same(fresh, reseeded),
        f"reset(seed={seed}) after {compare} steps did not repeat the first {compare} observations",
    )
    expect(
        not _same(fresh, other), f"seeds {seed} and {seed + 1} gave identical first {compare} observations"
    )

    if horizon:
        env = make_multiagent_env(spec, seed)
        env.reset_arrays()
        t, end = 0, None
        zero = np.zeros((n, act_dim), np.float32)
        while end is None and t <= spec.horizon:
            step = env.step_arrays(zero)
            t += 1
            if step.terminated or step.truncated:
                end = step
        expect(end is not None, f"no episode end within the declared horizon {spec.horizon}")
        if end is not None and end.truncated:
            expect(t == spec.horizon, f"truncated at step {t}, but the declared horizon is {spec.horizon}")
        env.close()


def check_suite(suite: Suite, **kwargs: Any) -> None:
    """`check_task` (with `kwargs`) on every task of a suite (and `check_multiagent_task` on its multi-agent
    ones), plus the suite's own promises: every preset's
    budget resolves for every task, and the default agents (and each preset's own comparison,
    `Suite.preset_agents`) are valid specs of registered agents.

    Raises one `ConformanceError` for the whole suite, listing every problem of every task."""
    from viac_bench.core import agentspec

    problems: list[str] = []
    comparisons = {"default agent": suite.default_agents}
    comparisons.update({f"preset {p!r} agent": agents for p, agents in suite.preset_agents.items()})
    for what, agents in comparisons.items():
        for spec in agents:
            try:
                agentspec.parse(spec)
            except Exception as exc:  # noqa: BLE001 - an unknown or broken agent is one more broken promise
                problems.append(f"{what} {spec!r}: {type(exc).__name__}: {exc}")
    for t in suite.tasks:
        for preset in suite.presets:
            try:
                suite.budget(preset, t)
            except Exception as exc:  # noqa: BLE001
                problems.append(f"task {t.id}: preset {preset!r}: {type(exc).__name__}: {exc}")
        checks = (check_task, check_multiagent_task) if t.multiagent else (check_task,)
        for check in checks:
            try:
                check(t, **kwargs)
            except ConformanceError as exc:
                problems.append(str(exc).replace("\n", "\n  "))
    if problems:
        raise ConformanceError(f"suite {suite.name} breaks its promises:\n  " + "\n  ".join(problems))


# --- agents and operators -------------------------------------------------------------------------

REQUIRED_METRICS = ("critic_loss", "target_mean", "bootstrap_mean")


def random_batch(
    obs_dim: int, act_dim: int, size: int, generator: Any, team: Team | None = None, out_of_play: float = 0.1
) -> Any:
    """A `viac_bench.learning.buffer.Batch` of random transitions (about 10% terminated, 10% truncated). With
    `team`,
    observations are `TeamEnv`'s: each agent's row (zeros past its own size) and the in-play mask, an agent
    out of play (its row zeros, mask 0.0) with probability `out_of_play` at each state."""
    import torch

    from viac_bench.contracts import Batch

    g = generator
    batch = Batch(
        obs=torch.randn(size, obs_dim, generator=g),
        action=torch.rand(size, act_dim, generator=g) * 2 - 1,
        reward=torch.randn(size, generator=g),
        next_obs=torch.randn(size, obs_dim, generator=g),
        terminated=(torch.rand(size, generator=g) < 0.1).float(),
        truncated=(torch.rand(size, generator=g) < 0.1).float(),
    )
    if team is None:
        return batch
    return dataclasses.replace(
        batch,
        obs=_team_obs(team, batch.obs, g, out_of_play),
        next_obs=_team_obs(team, batch.next_obs, g, out_of_play),
    )


def _team_obs(team: Team, obs: Any, generator: Any, out_of_play: float) -> Any:
    """Random team observations [B, team_obs_dim] made valid: padding and rows out of play zeroed, the mask
    1.0 / 0.0."""
    import torch

    rows, _ = split_team_obs(team, obs)
    own = (torch.arange(team.obs_dim) < torch.tensor(team.obs_dims).unsqueeze(-1)).float()  # [n, obs_dim]
    in_play = (torch.rand(obs.shape[0], team.n_agents, generator=generator) >= out_of_play).float()
    rows = rows * own * in_play.unsqueeze(-1)
    return torch.cat([rows.flatten(-2), in_play], dim=-1)


class _SpyOperator:
    """Delegates to an operator and counts the agent's calls of it (does the agent use its hook?)."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.calls = {"setup": 0, "next_value": 0, "critic_loss": 0}
        self.model: Any = None
        self.problems: dict[str, str] = {}
        """The first problem seen with what each hook gave (the agent's own shapes, inside a real update)."""

    def setup(self, model: Any) -> None:
        self.calls["setup"] += 1
        self.model = model
        self.inner.setup(model)

    def next_value(self, model: Any, batch: Any) -> Any:
        self.calls["next_value"] += 1
        value = self.inner.next_value(model, batch)
        want, got = tuple(batch.reward.shape), tuple(getattr(value, "shape", ()))
        if got != want:  # [B, 1] against a [B] reward broadcasts to a [B, B] target without an error
            self.problems.setdefault(
                "next_value",
                f"inside update, operator.next_value gave shape {list(got)} for a batch whose reward is "
                f"{list(want)}: the TD target would broadcast it silently; the operator, or the ValueModel "
                "methods it calls (target_actions, target_q, soft_value), give a wrong shape",
            )
        return value

    def critic_loss(self, td_error: Any) -> Any:
        self.calls["critic_loss"] += 1
        loss = self.inner.critic_loss(td_error)
        if getattr(loss, "shape", None) != ():
            self.problems.setdefault(
                "critic_loss",
                f"inside update, operator.critic_loss gave shape {list(getattr(loss, 'shape', []))} for TD "
                f"errors {list(td_error.shape)}; it must be a scalar",
            )
        return loss

    def state_dict(self) -> dict[str, Any]:
        return self.inner.state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.inner.load_state_dict(state)


def check_agent(
    spec: str,
    obs_dim: int = 5,
    act_dim: int = 2,
    seed: int = 0,
    batch_size: int = 32,
    updates: int = 10,
    team: Team | None = None,
) -> None:
    """Check that the agent of `spec` keeps the contract of `viac_bench.contracts.Agent`.

    Builds it for small random observations, then checks: it calls `operator.setup(agent)` once when built,
    and `operator.next_value` and `operator.critic_loss` once per update (the operator hook is really used),
    the first giving the batch reward's shape and the second a scalar (a [B, 1] next value broadcasts against
    a [B] reward without an error);
    `act` gives float32 [act_dim] actions in [-1, 1], deterministic acting is repeatable; `update` returns
    finite floats including the required metrics (and `actor_loss` within `updates` updates); `q_value` gives
    finite [N]; the same seed builds the same agent; the critic target is `td_target`'s: with every
    transition terminated, `target_mean` is the mean reward, and with every transition truncated (not
    terminated) it is the mean reward plus gamma * `bootstrap_mean`; and the state_dict round trip is exact:
    an agent restored (through `torch.save` and `torch.load(weights_only=True)`) into a differently seeded
    instance makes the same next `updates` updates, metrics, actions and values as the agent never saved (a
    mismatch names the first metric that differs).
    An algorithm that declares `supports_seed_axis` is also built with two seeds at once: each seed's
    metrics over `updates` updates, actions and values must equal those of the agent built with that seed
    alone (float tolerance), which is what `viac-bench run --vectorize-seeds` relies on. The optional members
    (viac_bench.contracts.Agent), where the agent has them: `make_replay_buffer` gives a `ReplayBuffer` whose
    batches the agent updates on with finite metrics; an agent that `defers_updates` has an `end_episode`
    that returns a bool; `evaluation_policy()` is a JSON object.

    An algorithm that learns a team (`learns_team`, such as matd3) is checked on `team` (default: two
    agents, `TEST_TEAM`) in the layout of `viac_bench.envs.multiagent.TeamEnv`; `obs_dim` and `act_dim` are
    then
    the team's.

    A bad spec raises `UsageError` as everywhere; anything the agent raises is reported as a problem.
    """
    from viac_bench.core import agentspec

    parsed = agentspec.parse(spec)
    team, obs_dim, act_dim = _team_of(parsed, team, obs_dim, act_dim)
    problems: list[str] = []
    try:
        _check_agent(parsed, obs_dim, act_dim, seed, batch_size, updates, problems, team)
        if parsed.supports_seed_axis:
            _check_seed_axis(parsed, obs_dim, act_dim, seed, batch_size, updates, problems, team)
    except Exception as exc:  # noqa: BLE001 - a crash is one more broken promise, reported with the others
        problems.append(f"raised {type(exc).__name__}: {exc}")
    if problems:
        raise ConformanceError(
            f"agent {parsed.canonical} breaks the agent contract:\n  " + "\n  ".join(problems)
        )


def _check_seed_axis(
    parsed: Any,
    obs_dim: int,
    act_dim: int,
    seed: int,
    batch_size: int,
    updates: int,
    problems: list[str],
    team: Team | None,
) -> None:
    import torch

    from viac_bench.learning.buffer import stack_batches

    seeds = [seed, seed + 1]
    batched = parsed.build(obs_dim, act_dim, seeds, team=team)
    singles = [parsed.build(obs_dim, act_dim, s, team=team) for s in seeds]
    gen = torch.Generator().manual_seed(seed + 7)
    for i in range(updates):
        per_seed = [random_batch(obs_dim, act_dim, batch_size, gen, team) for _ in seeds]
        m = batched.update(stack_batches(per_seed))
        for k, (agent, b) in enumerate(zip(singles, per_seed, strict=True)):
            mk = agent.update(b)
            if set(mk) != set(m):
                problems.append(f"seed axis: update {i} metrics {sorted(m)} vs one seed's {sorted(mk)}")
                return
            bad = [n for n, v in mk.items() if not np.isclose(m[n][k], v, rtol=1e-4, atol=1e-5)]
            if bad:
                problems.append(
                    f"seed axis: update {i}, seed {seeds[k]}: {bad} differ from the agent built with that "
                    f"seed alone ({[(m[n][k], mk[n]) for n in bad]})"
                )
                return
    rng = np.random.default_rng(seed)
    obs = rng.standard_normal((len(seeds), 3, obs_dim)).astype(np.float32)
    act = rng.uniform(-1, 1, (len(seeds), 3, act_dim)).astype(np.float32)
    acts, qs = batched.act(obs, explore=False), batched.q_value(obs, act)
    for k, agent in enumerate(singles):
        if not np.allclose(acts[k], agent.act(obs[k], explore=False), atol=1e-5):
            problems.append(f"seed axis: seed {seeds[k]}'s deterministic actions differ from its own agent's")
        if not np.allclose(qs[k], agent.q_value(obs[k], act[k]), rtol=1e-4, atol=1e-4):
            problems.append(f"seed axis: seed {seeds[k]}'s q_value differs from its own agent's")


def _check_agent(
    parsed: Any,
    obs_dim: int,
    act_dim: int,
    seed: int,
    batch_size: int,
    updates: int,
    problems: list[str],
    team: Team | None,
) -> None:
    import io

    import torch

    from viac_bench.contracts import Agent
    from viac_bench.core import registry

    expect = _expecter(problems)

    algo, op = registry.agents.get(parsed.algorithm), registry.operators.get(parsed.operator)
    spy = _SpyOperator(op.build(parsed.operator_config))
    agent = algo.build(obs_dim, act_dim, parsed.config, spy, seed, **_team_kwargs(team))
    expect(isinstance(agent, Agent), f"{type(agent).__name__} does not implement viac_bench.contracts.Agent")
    expect(
        spy.calls["setup"] == 1 and spy.model is agent,
        f"building the agent must call operator.setup(agent) once; it was called {spy.calls['setup']} time(s)"
        + ("" if spy.model is None or spy.model is agent else " with another object"),
    )
    for attr in ("gamma", "batch_size", "buffer_size", "learning_starts", "replay_ratio"):
        # the env loop reads these from agent.config: they must be the ones the spec (and the run key) says
        if not hasattr(agent.config, attr):
            problems.append(f"agent.config has no {attr!r}")
        elif getattr(agent.config, attr) != getattr(parsed.config, attr, None):
            problems.append(
                f"agent.config.{attr} is {getattr(agent.config, attr)!r}, not the built config's "
                f"{getattr(parsed.config, attr, None)!r}"
            )

    rng = np.random.default_rng(seed)
    obs = rng.standard_normal(obs_dim).astype(np.float32)
    for explore in (False, True):
        a = agent.act(obs, explore=explore)
        ok = isinstance(a, np.ndarray) and a.shape == (act_dim,) and a.dtype == np.float32
        expect(
            ok,
            f"act(explore={explore}) must give float32 [{act_dim}], got {getattr(a, 'dtype', type(a))} "
            f"{getattr(a, 'shape', '')}",
        )
        if ok:
            expect(bool(np.all((a >= -1) & (a <= 1))), f"act(explore={explore}) left [-1, 1]: {a}")
    expect(
        np.array_equal(agent.act(obs, False), agent.act(obs, False)), "deterministic act is not repeatable"
    )
    same = parsed.build(obs_dim, act_dim, seed, team=team)
    expect(
        np.array_equal(agent.act(obs, False), same.act(obs, False)), "the same seed built a different agent"
    )

    gen = torch.Generator().manual_seed(seed)
    batches = [random_batch(obs_dim, act_dim, batch_size, gen, team) for _ in range(2 * updates)]
    seen: set[str] = set()
    for i, b in enumerate(batches[:updates]):
        m = agent.update(b)
        seen |= set(m)
        missing = [k for k in REQUIRED_METRICS if k not in m]
        expect(not missing, f"update {i}: metrics lack {missing}")
        bad = {k: v for k, v in m.items() if not (isinstance(v, float) and np.isfinite(v))}
        expect(not bad, f"update {i}: metrics must be finite floats, got {bad}")
    expect("actor_loss" in seen, f"no update among the first {updates} reported actor_loss")
    for hook in ("next_value", "critic_loss"):
        expect(
            spy.calls[hook] == updates,
            f"{updates} updates called operator.{hook} {spy.calls[hook]} time(s); the critic target must go "
            "through the operator hook once per update",
        )
    problems.extend(spy.problems.values())

    q = agent.q_value(
        rng.standard_normal((7, obs_dim)).astype(np.float32),
        rng.uniform(-1, 1, (7, act_dim)).astype(np.float32),
    )
    ok = isinstance(q, np.ndarray) and q.shape == (7,)
    expect(ok, f"q_value must give [N], got {getattr(q, 'shape', q)}")
    if ok:
        expect(bool(np.all(np.isfinite(q))), "q_value gave non-finite values")

    _check_target(parsed, obs_dim, act_dim, seed, batch_size, expect, team)
    _check_optional_members(parsed, obs_dim, act_dim, seed, batch_size, updates, expect, team)

    buf = io.BytesIO()
    torch.save(agent.state_dict(), buf)
    buf.seek(0)
    restored = parsed.build(obs_dim, act_dim, seed + 1, team=team)
    restored.load_state_dict(torch.load(buf, weights_only=True))
    for i, b in enumerate(batches[updates:]):
        m1, m2 = agent.update(b), restored.update(b)
        if m1 != m2:
            expect(
                False,
                f"after load_state_dict, update {i} differs first in {_first_difference(m1, m2)} "
                f"(the agent never saved vs the restored one); {_RESTORE_HINT}",
            )
            break
    for explore in (False, True):
        expect(
            np.array_equal(agent.act(obs, explore), restored.act(obs, explore)),
            f"after load_state_dict and {updates} updates, act(explore={explore}) differs; {_RESTORE_HINT}",
        )
    qo = rng.standard_normal((7, obs_dim)).astype(np.float32)
    qa = rng.uniform(-1, 1, (7, act_dim)).astype(np.float32)
    expect(
        np.array_equal(agent.q_value(qo, qa), restored.q_value(qo, qa)),
        f"after load_state_dict q_value differs; {_RESTORE_HINT}",
    )


_RESTORE_HINT = (
    "the usual cause: state_dict() leaves out an optimizer's state or a random generator's state (or "
    "load_state_dict does not restore it)"
)


def _first_difference(a: dict[str, Any], b: dict[str, Any]) -> str:
    """The first metric (in `a`'s order) whose value differs between two updates' metrics, and both values."""
    for key in [*a, *(k for k in b if k not in a)]:
        if key not in b or key not in a:
            return f"{key!r} (reported by only one of them)"
        if a[key] != b[key]:
            return f"{key!r}: {a[key]!r} vs {b[key]!r}"
    return "nothing"


def _check_optional_members(
    parsed: Any,
    obs_dim: int,
    act_dim: int,
    seed: int,
    size: int,
    updates: int,
    expect: Any,
    team: Team | None,
) -> None:
    """The agent's optional members (viac_bench.contracts.Agent), where it has them: its own buffer is a
    `ReplayBuffer` it trains from; an agent that defers updates has `end_episode` returning a bool; and
    `evaluation_policy()` is a JSON object (the store keeps it)."""
    import json

    from viac_bench.learning.buffer import ReplayBuffer

    agent = parsed.build(obs_dim, act_dim, seed, team=team)
    make = getattr(agent, "make_replay_buffer", None)
    if make is not None:
        buf = make(obs_dim, act_dim, 4 * size, seed, 0)
        expect(
            isinstance(buf, ReplayBuffer), f"make_replay_buffer gave {type(buf).__name__}, not a ReplayBuffer"
        )
        if isinstance(buf, ReplayBuffer):
            rng = np.random.default_rng(seed)
            for _ in range(4 * size):
                o, o2 = rng.standard_normal((2, obs_dim)).astype(np.float32)
                a = rng.uniform(-1, 1, act_dim).astype(np.float32)
                buf.add(o, a, float(rng.standard_normal()), o2, False, False)
            for i in range(updates):  # the batches of its own buffer, as the loop samples them
                m = agent.update(buf.sample(size))
                bad = {k: v for k, v in m.items() if not (isinstance(v, float) and np.isfinite(v))}
                expect(
                    not bad, f"update {i} on its own buffer's batches: metrics must be finite floats: {bad}"
                )
    if getattr(agent, "defers_updates", False):
        end = getattr(agent, "end_episode", None)
        expect(callable(end), "an agent that defers_updates needs end_episode(episode_return) -> bool")
        if callable(end):
            verdict = end(0.0)
            expect(isinstance(verdict, bool), f"end_episode must return a bool, got {verdict!r}")
    policy = getattr(agent, "evaluation_policy", None)
    if policy is not None:
        p = policy()
        try:
            ok = isinstance(p, dict) and json.loads(json.dumps(p)) == p
        except (TypeError, ValueError):
            ok = False
        expect(ok, f"evaluation_policy() must give a JSON object (the store keeps it), got {p!r}")


def _check_target(
    parsed: Any, obs_dim: int, act_dim: int, seed: int, size: int, expect: Any, team: Team | None
) -> None:
    """`terminated` stops bootstrapping and `truncated` does not (the target is `td_target`'s)."""
    import torch

    agent = parsed.build(obs_dim, act_dim, seed, team=team)
    b = random_batch(obs_dim, act_dim, size, torch.Generator().manual_seed(seed + 7), team, 0.0)
    ones, zeros = torch.ones(size), torch.zeros(size)
    reward = b.reward.mean().item()
    m = agent.update(type(b)(b.obs, b.action, b.reward, b.next_obs, terminated=ones, truncated=zeros))
    got = m.get("target_mean", float("nan"))
    expect(
        abs(got - reward) <= 1e-5 * max(1.0, abs(reward)),
        f"with every transition terminated, target_mean must be the mean reward {reward:.6g}, got {got:.6g}: "
        "`terminated` must stop bootstrapping (td_target(reward, terminated, gamma, next_value))",
    )
    m = agent.update(type(b)(b.obs, b.action, b.reward, b.next_obs, terminated=zeros, truncated=ones))
    gamma = float(agent.config.gamma)
    want = reward + gamma * m.get("bootstrap_mean", float("nan"))
    got = m.get("target_mean", float("nan"))
    expect(
        abs(got - want) <= 1e-5 * max(1.0, abs(want)),
        f"with every transition truncated, target_mean must be mean reward + gamma * bootstrap_mean = "
        f"{want:.6g}, got {got:.6g}: a time-limit truncation must not stop bootstrapping",
    )


def check_operator(name: str, **kwargs: Any) -> None:
    """Check operator `name` (it may carry options: `softmax:n=4`) with every registered algorithm.

    For each algorithm: the operator itself, on that agent as its `ValueModel`: `next_value` gives a finite
    [B] tensor that carries no gradient, and `critic_loss` turns TD errors [n_critics, B] (for one and for two
    critics) into a finite scalar that a gradient flows back through; then `check_agent` (with `kwargs`) of
    the algorithm with this operator. Raises one `ConformanceError` listing the problems of every algorithm.
    """
    from viac_bench.contracts.errors import DuplicateNameError, PluginLoadError, ViacError
    from viac_bench.core import registry

    problems: list[str] = []
    for algo in registry.agents.names():
        spec = f"{algo}+{name}"
        try:
            _check_operator_on(spec, problems, **kwargs)
            check_agent(spec, **kwargs)
        except ConformanceError as exc:
            problems.append(str(exc).replace("\n", "\n  "))
        except ViacError as exc:  # a bad option, or a plugin that does not load
            problems.append(f"{spec}: {type(exc).__name__}: {exc}")
            if not isinstance(exc, DuplicateNameError | PluginLoadError):
                break  # the operator's own spec is bad: the same for every algorithm
    if problems:
        raise ConformanceError(f"operator {name} breaks the operator contract:\n  " + "\n  ".join(problems))


def _value_batch(model: Any, batch: Any) -> Any:
    """A replay batch as `model` hands it to its operator: its `value_batch` where it has one (its device,
    seed axis and any axes of its own, such as itd3's agents), else the batch itself."""
    convert = getattr(model, "value_batch", None)
    return batch if convert is None else convert(batch)


def _check_operator_on(
    spec: str,
    problems: list[str],
    obs_dim: int = 5,
    act_dim: int = 2,
    seed: int = 0,
    batch_size: int = 32,
    **_: Any,
) -> None:
    import torch

    from viac_bench.core import agentspec, registry
    from viac_bench.learning.buffer import stack_batches

    parsed = agentspec.parse(spec)
    team, obs_dim, act_dim = _team_of(parsed, None, obs_dim, act_dim)
    where = f"{parsed.canonical}: operator"
    try:
        # An agent with a seed axis hands operators [S, B, ...] tensors: S = 2 here, and each seed's
        # bootstrap must be the one a one-seed agent gets from the same operator (no mixing across seeds).
        lead = parsed.supports_seed_axis
        seeds: list[int] = [seed, seed + 1] if lead else [seed]
        gen = torch.Generator().manual_seed(seed)
        batches = [random_batch(obs_dim, act_dim, batch_size, gen, team) for _ in seeds]
        op = registry.operators.get(parsed.operator).build(parsed.operator_config)
        build = registry.agents.get(parsed.algorithm).build
        model = build(obs_dim, act_dim, parsed.config, op, seeds if lead else seed, **_team_kwargs(team))
        # As the agent hands it to its operator, the bootstrap of the reward's shape.
        batch = _value_batch(model, stack_batches(batches) if lead else batches[0])
        want = tuple(batch.reward.shape)
        v = op.next_value(model, batch)
        if not (isinstance(v, torch.Tensor) and v.shape == want):
            got = getattr(v, "shape", type(v))
            problems.append(
                f"{where}.next_value must give a tensor {list(want)} (the reward's shape), got {got}"
            )
        else:
            if not bool(torch.isfinite(v).all()):
                problems.append(f"{where}.next_value gave non-finite values")
            if v.requires_grad:
                problems.append(f"{where}.next_value must carry no gradient (compute it under no_grad)")
            for k, s in enumerate(seeds if lead else []):
                op_k = registry.operators.get(parsed.operator).build(parsed.operator_config)
                alone = build(obs_dim, act_dim, parsed.config, op_k, s, **_team_kwargs(team))
                v_k = op_k.next_value(alone, _value_batch(alone, stack_batches([batches[k]])))[0]
                if not torch.allclose(v[k], v_k, rtol=1e-4, atol=1e-5):
                    problems.append(
                        f"{where}.next_value of seed {k} of a two-seed agent differs from a one-seed "
                        "agent's: it mixes the leading (seed) axis; read shapes from the right"
                    )
        for critics in (1, 2):
            td = torch.randn(
                critics, batch_size, generator=torch.Generator().manual_seed(seed)
            ).requires_grad_()
            loss = op.critic_loss(td)
            if not (isinstance(loss, torch.Tensor) and loss.dim() == 0 and bool(torch.isfinite(loss))):
                problems.append(
                    f"{where}.critic_loss of [{critics}, B] must give a finite scalar, got {loss!r}"
                )
                continue
            loss.backward()
            if (
                td.grad is None
                or not bool(torch.isfinite(td.grad).all())
                or not bool(td.grad.abs().sum() > 0)
            ):
                problems.append(
                    f"{where}.critic_loss of [{critics}, B]: no finite gradient reaches the TD errors"
                )
    except Exception as exc:  # noqa: BLE001 - a crash is one more broken promise
        problems.append(f"{where} raised {type(exc).__name__}: {exc}")
