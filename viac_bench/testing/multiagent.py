"""`check_multiagent_task`: a multi-agent task keeps every promise of the multi-agent task interface
(viac_bench.envs.multiagent), through the learner's arrays and PettingZoo's dict API alike."""

from __future__ import annotations

from typing import Any

import numpy as np

from viac_bench.contracts import TaskSpec
from viac_bench.envs import make_multiagent_env
from viac_bench.envs.multiagent import Team
from viac_bench.testing._shared import Expect, conformance, expecter, same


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
    with conformance(f"task {spec.id}", "the multi-agent task interface") as problems:
        if not spec.multiagent:
            problems.append("is not multi-agent: it declares no team_reward")
            return
        expect = expecter(problems)
        env = make_multiagent_env(spec, seed)
        _check_team(spec, env, expect)
        _check_array_steps(spec, env, seed, steps, expect)
        _check_dict_api(env, expect)
        env.close()
        _check_seeding(spec, seed, compare, expect)
        if horizon:
            _check_horizon(spec, seed, env.team, expect)


def _check_team(spec: TaskSpec, env: Any, expect: Expect) -> None:
    """The agent list, the team it describes (agents, declared team reward) and every agent's spaces."""
    # lazy: gymnasium, imported only when an env is made
    import gymnasium as gym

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


class _ArrayChecker:
    """Checks what one `reset_arrays` or `step_arrays` of `env` gave, on its own: the observations (shape,
    dtype, finiteness, zero padding, zero rows for agents that did not act, the joint observation), the
    masks' types and their agreement with `env.agents`, the team's flags."""

    def __init__(self, env: Any, expect: Expect) -> None:
        self.env, self.expect = env, expect
        self.team, self.agents = env.team, tuple(env.possible_agents)
        team = self.team
        # [n, obs_dim]: True where an entry is the agent's own, False on padding
        self.own = np.arange(team.obs_dim)[None, :] < np.asarray(team.obs_dims)[:, None]

    def __call__(self, step: Any, where: str) -> bool:
        """False where the observations are not even an array of the team's shape (the other checks would
        only fail on it)."""
        expect, team = self.expect, self.team
        n, obs_dim = team.n_agents, team.obs_dim
        obs = step.obs
        ok = isinstance(obs, np.ndarray) and obs.dtype == np.float32 and obs.shape == (n, obs_dim)
        expect(ok, f"{where}: obs must be float32 {(n, obs_dim)}, got {getattr(obs, 'shape', type(obs))}")
        if not ok:
            return False
        expect(bool(np.all(np.isfinite(obs))), f"{where}: observations have non-finite values")
        expect(not obs[~self.own].any(), f"{where}: padding past an agent's observation size is not zero")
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
            sorted(np.asarray(self.agents)[step.alive]) == sorted(self.env.agents),
            f"{where}: alive mask {step.alive} differs from agents {self.env.agents}",
        )
        expect(
            isinstance(step.terminated, bool) and isinstance(step.truncated, bool),
            f"{where}: the team's terminated and truncated must be bools",
        )
        expect(
            not (step.terminated and step.truncated), f"{where}: the team is both terminated and truncated"
        )
        return True


def _check_array_steps(spec: TaskSpec, env: Any, seed: int, steps: int, expect: Expect) -> None:
    """A reset, then `steps` steps through the learner's arrays (the action bounds -1 and +1 first, then
    random actions; NaN in the rows of agents that have left), resetting at episode ends: every step's
    arrays, and across steps the masks, rewards, returns and the episode's end."""
    team = env.team
    n, act_dim = team.n_agents, team.act_dim
    check_arrays = _ArrayChecker(env, expect)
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
        _check_step_rewards(spec, step, n, where, expect)
        over = _check_step_end(step, where, expect)
        team_return += step.reward
        agent_returns += step.rewards
        expect(bool(np.isclose(env.episode_return, team_return)), f"{where}: episode_return is not the sum")
        expect(bool(np.allclose(env.agent_returns, agent_returns)), f"{where}: agent_returns is not the sum")
        alive = step.alive
        if over:
            again = env.reset_arrays()
            check_arrays(again, f"reset after {where}")
            alive, team_return, agent_returns = again.alive, 0.0, np.zeros(n)


def _check_step_rewards(spec: TaskSpec, step: Any, n: int, where: str, expect: Expect) -> None:
    """Finite per-agent rewards, none for an agent that did not act, and the team reward their declared
    reduction (`spec.team_reward`)."""
    r = step.rewards
    expect(r.shape == (n,) and bool(np.all(np.isfinite(r))), f"{where}: rewards must be finite [{n}]")
    expect(not r[~step.acted].any(), f"{where}: an agent that did not act has a reward")
    acted_r = r[step.acted]
    want = float(acted_r.sum() if spec.team_reward == "sum" else acted_r.mean()) if acted_r.size else 0.0
    expect(
        isinstance(step.reward, float) and bool(np.isclose(step.reward, want)),
        f"{where}: team reward {step.reward}, the {spec.team_reward} of the agents' rewards is {want}",
    )


def _check_step_end(step: Any, where: str, expect: Expect) -> bool:
    """An agent's flags set only where it acted, and it leaves when one is; the team's episode ends exactly
    when no agent is left, terminated when every agent that acted terminated. Whether it ended."""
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
    return over


def _check_dict_api(env: Any, expect: Expect) -> None:
    """PettingZoo's dict API, in a new episode: keys of the agents that acted, float32 observations, float
    rewards, bool flags."""
    team, agents = env.team, tuple(env.possible_agents)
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


def _rollout(env: Any, steps: int, seed: int | None = None) -> list[np.ndarray]:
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


def _check_seeding(spec: TaskSpec, seed: int, compare: int, expect: Expect) -> None:
    """The same seed gives the same first `compare` observations under the same actions, from a fresh env
    and from a reset with that seed after those steps; the next seed gives others."""
    env_a, env_b, env_c = (make_multiagent_env(spec, s) for s in (seed, seed, seed + 1))
    fresh, twice, other = (_rollout(e, compare) for e in (env_a, env_b, env_c))
    reseeded = _rollout(env_a, compare, seed=seed)
    for e in (env_a, env_b, env_c):
        e.close()
    expect(
        same(fresh, twice), f"seed {seed} twice gave different observations within the first {compare} steps"
    )
    expect(
        same(fresh, reseeded),
        f"reset(seed={seed}) after {compare} steps did not repeat the first {compare} observations",
    )
    expect(not same(fresh, other), f"seeds {seed} and {seed + 1} gave identical first {compare} observations")


def _check_horizon(spec: TaskSpec, seed: int, team: Team, expect: Expect) -> None:
    """One episode of `team` under zero actions ends no later than the declared horizon and, when truncated,
    exactly at it."""
    env = make_multiagent_env(spec, seed)
    env.reset_arrays()
    t, end = 0, None
    zero = np.zeros((team.n_agents, team.act_dim), np.float32)
    while end is None and t <= spec.horizon:
        step = env.step_arrays(zero)
        t += 1
        if step.terminated or step.truncated:
            end = step
    expect(end is not None, f"no episode end within the declared horizon {spec.horizon}")
    if end is not None and end.truncated:
        expect(t == spec.horizon, f"truncated at step {t}, but the declared horizon is {spec.horizon}")
    env.close()
