"""Conformance checks a plugin author runs on their own tasks (agents and operators join with their issue).

    from viac_bench.testing import check_task
    check_task(MY_SUITE.task("my-task"))

Each check raises `ConformanceError` listing every broken promise it found, not only the first.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from viac_bench.api import Suite, TaskSpec


class ConformanceError(AssertionError):
    """A task, agent or operator breaks the contract; the message lists each problem on its own line."""


def _rollout(spec: TaskSpec, seed: int, steps: int) -> tuple[list[np.ndarray], Any]:
    """`steps` observations under a fixed action sequence (resetting at episode ends), and the env."""
    env = spec.make(seed)
    rng = np.random.default_rng(12345)  # the same actions for every seed: only the env's seed differs
    obs, _ = env.reset()
    out = [obs]
    for _ in range(steps - 1):
        obs, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, env.action_space.shape))
        if terminated or truncated:
            obs, _ = env.reset()
        out.append(obs)
    return out, env


def check_task(
    spec: TaskSpec, seed: int = 0, steps: int = 50, compare: int = 20, horizon: bool = True
) -> None:
    """Check that `spec.make(seed)` keeps every promise of the task interface (viac_bench.envs).

    Makes the env, resets it, takes `steps` random steps (including the action bounds -1 and +1), checks
    spaces, dtypes, finiteness, success and goal information; then checks reproducibility (the same seed gives
    the same first `compare` observations under the same actions, another seed differs) and, with `horizon`,
    that one episode ends no later than the declared horizon and by truncation exactly at it.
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

    def expect(cond: bool, msg: str) -> None:
        if not cond:
            problems.append(msg)

    env = spec.make(seed)
    obs_space, act_space = env.observation_space, env.action_space
    expect(
        isinstance(obs_space, gym.spaces.Box) and obs_space.dtype == np.float32 and len(obs_space.shape) == 1,
        f"observation space must be a flat float32 Box, got {obs_space}",
    )
    expect(
        isinstance(act_space, gym.spaces.Box)
        and len(act_space.shape) == 1
        and np.all(act_space.low == -1.0)
        and np.all(act_space.high == 1.0),
        f"action space must be Box(-1, 1) of one axis, got {act_space}",
    )

    def check_obs(obs: Any, where: str) -> None:
        ok = isinstance(obs, np.ndarray) and obs.dtype == np.float32 and obs.shape == obs_space.shape
        expect(
            ok,
            f"{where}: observation must be float32 {obs_space.shape}, got {type(obs).__name__} "
            f"{getattr(obs, 'dtype', '')} {getattr(obs, 'shape', '')}",
        )
        if ok:
            expect(bool(np.all(np.isfinite(obs))), f"{where}: observation has non-finite values")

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
            r = env.compute_reward(info["achieved_goal"], info["desired_goal"], info)
            expect(
                np.isclose(float(r), reward), f"{where}: compute_reward gives {float(r)}, step gave {reward}"
            )
        if terminated or truncated:
            obs, info = env.reset()
            check_obs(obs, f"reset after {where}")
    env.close()

    first, env_a = _rollout(spec, seed, compare)
    again, env_b = _rollout(spec, seed, compare)
    other, env_c = _rollout(spec, seed + 1, compare)
    for e in (env_a, env_b, env_c):
        e.close()
    same = all(np.array_equal(a, b) for a, b in zip(first, again, strict=True))
    expect(same, f"seed {seed} twice gave different observations within the first {compare} steps")
    differs = any(not np.array_equal(a, b) for a, b in zip(first, other, strict=True))
    expect(differs, f"seeds {seed} and {seed + 1} gave identical first {compare} observations")

    if horizon:
        env = spec.make(seed)
        env.reset()
        t, terminated, truncated = 0, False, False
        zero = np.zeros(shape, np.float32)
        while not (terminated or truncated) and t <= spec.horizon:
            _, _, terminated, truncated, _ = env.step(zero)
            t += 1
        expect(terminated or truncated, f"no episode end within the declared horizon {spec.horizon}")
        if truncated and not terminated:
            expect(t == spec.horizon, f"truncated at step {t}, but the declared horizon is {spec.horizon}")
        env.close()


def check_suite(suite: Suite, **kwargs: Any) -> None:
    """`check_task` on every task of a suite, plus the suite's own budgets."""
    for t in suite.tasks:
        for preset in suite.presets:
            suite.budget(preset, t)
        check_task(t, **kwargs)
