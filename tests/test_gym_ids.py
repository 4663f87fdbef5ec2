"""Every registered task is a Gymnasium id (viac_bench.core.gym_ids) that the field's own checkers accept.

Parametrized over the registry, so a third party's installed suite is checked the same way. The checkers
are Gymnasium's `check_env` (spaces, reset seeding and determinism, step determinism, data not reused) and
Stable-Baselines3's (which takes an env whose unwrapped one has `compute_reward` for a GoalEnv).
"""

from __future__ import annotations

import importlib.metadata as md
import subprocess
import sys
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import viac_bench.core.gym_ids as gym_ids
from viac_bench.contracts import Budget, Normalizer, Suite, TaskSpec
from viac_bench.core import registry
from viac_bench.envs import GoalTaskEnv, TaskEnv, make_env

SPECS, _ = registry.task_index()
HEAVY_FAMILIES = {"metaworld"}  # about 4 s per make (MT1 builds 50 goal variations), several makes per check


def _param(tid: str) -> Any:
    marks = [pytest.mark.heavy, pytest.mark.slow] if SPECS[tid].family in HEAVY_FAMILIES else []
    return pytest.param(tid, marks=marks, id=tid)


TASKS = [_param(t) for t in SPECS]


def test_every_registered_task_has_an_id_that_pprint_registry_shows() -> None:
    ids = gym_ids.register()  # again: idempotent
    assert ids == sorted(gym_ids.gym_id(t) for t in SPECS.values())
    assert gym_ids.gym_id(SPECS["dmc/cheetah-run-v1"]) == "viac_bench/dmc-cheetah-run-v1"
    shown = gym.pprint_registry(disable_print=True)
    assert "===== viac_bench =====" in shown
    for gid in ids:
        assert gid.removeprefix("viac_bench/") in shown, gid


@pytest.fixture(scope="module", params=TASKS)
def two_envs(request: pytest.FixtureRequest) -> Iterator[tuple[str, gym.Env, gym.Env]]:
    """A task's id and two envs of it made without a seed, shared by the checkers' test and the seed test: a
    make builds the simulation (Meta-World's also its 50 goal variations); the checks only reset and step."""
    task_id = request.param
    gid = gym_ids.gym_id(SPECS[task_id])
    a, b = gym.make(gid), gym.make(gid)
    yield task_id, a, b
    a.close(), b.close()


def test_gymnasium_and_sb3_checkers_accept_the_task(two_envs: tuple[str, gym.Env, gym.Env]) -> None:
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    task_id, *flat = two_envs
    spec = SPECS[task_id]
    gid = gym_ids.gym_id(spec)
    forms = [False, True] if spec.goal_conditioned else [False]
    for goal_env in forms:
        env, other = (gym.make(gid, goal_env=True), gym.make(gid, goal_env=True)) if goal_env else flat
        assert type(env) is (GoalTaskEnv if goal_env else TaskEnv) and env.unwrapped is env
        assert env.spec is not None and env.spec.id == gid
        with warnings.catch_warnings():
            # Gymnasium's checker warns that an infinite Box bound is "probably too low/high": allowed only
            # for a side with an infinite bound, which the task has only where upstream has one
            # (test_task_hygiene); a finite side (Pendulum's, every side) must not be warned about.
            flat = gym.spaces.flatten_space(env.observation_space)
            for side, bound in (("minimum", flat.low), ("maximum", flat.high)):
                if np.any(np.isinf(bound)):
                    warnings.filterwarnings("ignore", message=f".*observation space {side} value")
                else:
                    warnings.filterwarnings("error", message=f".*observation space {side} value")
            check_env(env)
            sb3_check_env(other)
        if goal_env:
            env.close(), other.close()


def test_a_seed_given_to_reset_is_honoured(two_envs: tuple[str, gym.Env, gym.Env]) -> None:
    """Two envs made without a seed, reset with the same seed, give the same episode under the same actions
    (and another seed a different start), whatever they ran before. Meta-World ignored reset seeds before
    its builder saw to it."""
    _, a, b = two_envs
    a.reset(seed=7)  # a history before the seeded reset must not matter
    a.step(a.action_space.sample())
    first = [a.reset(seed=123)[0], b.reset(seed=123)[0]]
    np.testing.assert_array_equal(*first)
    rng = np.random.default_rng(0)
    for _ in range(5):
        action = rng.uniform(-1, 1, a.action_space.shape).astype(np.float32)
        np.testing.assert_array_equal(a.step(action)[0], b.step(action)[0])
    other = [b.reset(seed=s)[0] for s in (124, 125, 126)]
    assert any(not np.array_equal(first[0], o) for o in other)


def test_the_id_gives_the_runners_env() -> None:
    spec = SPECS["classic/Pendulum-v1"]
    mine, runners = gym.make(gym_ids.gym_id(spec), seed=3), make_env(spec, 3)
    np.testing.assert_array_equal(mine.reset()[0], runners.reset()[0])  # the first reset uses the make seed
    action = np.full(mine.action_space.shape, 0.5, np.float32)
    (obs_a, *rest_a), (obs_b, *rest_b) = mine.step(action), runners.step(action)
    np.testing.assert_array_equal(obs_a, obs_b)
    assert rest_a == rest_b  # reward, terminated, truncated, info
    assert np.array_equal(mine.action_space.sample(), runners.action_space.sample())


@pytest.mark.parametrize("task_id", [t for t, s in SPECS.items() if s.goal_conditioned])
def test_goal_conditioned_tasks_have_a_dict_form_and_the_flat_one_no_compute_reward(task_id: str) -> None:
    spec = SPECS[task_id]
    flat = gym.make(gym_ids.gym_id(spec), seed=0)
    assert not hasattr(flat, "compute_reward") and not hasattr(flat.unwrapped, "compute_reward")
    goal = gym.make(gym_ids.gym_id(spec), seed=0, goal_env=True)
    assert set(goal.observation_space.spaces) == {"observation", "achieved_goal", "desired_goal"}
    f_obs, f_info = flat.reset()
    g_obs, _ = goal.reset()
    gs = flat.goal_slice
    np.testing.assert_array_equal(f_obs, np.concatenate([g_obs["observation"], g_obs["desired_goal"]]))
    np.testing.assert_array_equal(g_obs["achieved_goal"], f_info["achieved_goal"])
    action = np.zeros(flat.action_space.shape, np.float32)
    f_obs, f_rew, *_ = flat.step(action)
    g_obs, g_rew, *_ = goal.step(action)
    assert f_rew == g_rew == float(goal.compute_reward(g_obs["achieved_goal"], g_obs["desired_goal"], {}))
    np.testing.assert_array_equal(f_obs[gs], g_obs["desired_goal"])


def test_a_task_without_goals_has_no_dict_form() -> None:
    from viac_bench.contracts.errors import UsageError

    with pytest.raises(UsageError, match="classic/Pendulum-v1 is not goal-conditioned"):
        gym.make("viac_bench/classic-Pendulum-v1", goal_env=True)


# --- third parties' suites get ids too, through the registry --------------------------------------------


def _pendulum(spec: TaskSpec, seed: int) -> gym.Env:
    return gym.make("Pendulum-v1", max_episode_steps=spec.horizon, disable_env_checker=True)


def test_a_suite_registered_at_run_time_gets_ids_on_the_next_register() -> None:
    task = TaskSpec("acme", "Swing", 3, "Pendulum-v1", _pendulum, 200, Normalizer(-1.0, 0.0, "test"))
    budget = Budget(1000, 500, 1, 1)
    suite = Suite("acme-suite", "test", (task,), {p: budget for p in ("paper", "quick", "smoke")}, "test")
    registry.suites.register("acme-suite", suite, "acme-plugin")
    try:
        assert "viac_bench/acme-Swing-v3" in gym_ids.register()
        env = gym.make("viac_bench/acme-Swing-v3", seed=1)
        assert env.task is task and env.reset()[0].shape == (3,)
    finally:
        registry.suites.unregister("acme-suite")
        gym.registry.pop("viac_bench/acme-Swing-v3", None)


@pytest.mark.skipif(
    not any(d.metadata["Name"] == "viac-bench-example-plugin" for d in md.distributions()),
    reason="the example plugin (pip install -e examples/plugin-agent) is the installed third party",
)
def test_an_installed_third_party_suite_has_ids_in_a_fresh_process() -> None:
    code = (
        "import gymnasium as gym, viac_bench.core.gym_ids;"
        "env = gym.make('viac_bench/delayed-Pendulum-v1', seed=0); env.reset(); print(type(env).__name__)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert proc.returncode == 0 and proc.stdout.strip() == "TaskEnv", proc.stderr


# --- a library of the field trains on an id --------------------------------------------------------------


@pytest.fixture
def sb3_logdir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """SB3's logger makes a folder per model, by default `SB3-<time>` in the system temp folder, kept."""
    monkeypatch.setenv("SB3_LOGDIR", str(tmp_path / "sb3"))


@pytest.mark.usefixtures("sb3_logdir")
def test_sb3_td3_trains_on_a_registered_id() -> None:
    from stable_baselines3 import TD3

    env = gym.make("viac_bench/classic-Pendulum-v1", seed=0)
    model = TD3("MlpPolicy", env, learning_starts=100, policy_kwargs={"net_arch": [32, 32]}, seed=0)
    model.learn(total_timesteps=300)
    assert model.num_timesteps == 300 and model.replay_buffer.size() == 300
    assert model._n_updates > 0  # it trained, not only collected
    action, _ = model.predict(env.reset(seed=1)[0], deterministic=True)
    assert action.shape == (1,) and np.all(np.abs(action) <= 1)


@pytest.mark.heavy
@pytest.mark.slow
@pytest.mark.usefixtures("sb3_logdir")
def test_sb3_her_trains_on_the_dict_form_of_a_goal_task() -> None:
    from stable_baselines3 import TD3, HerReplayBuffer

    env = gym.make("viac_bench/robotics-FetchReach-v1", seed=0, goal_env=True)
    model = TD3(
        "MultiInputPolicy",
        env,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs={"n_sampled_goal": 4, "goal_selection_strategy": "future"},
        learning_starts=100,
        policy_kwargs={"net_arch": [32, 32]},
        seed=0,
    )
    model.learn(total_timesteps=300)  # HER relabels with the env's compute_reward, through SB3's VecEnv
    assert model.num_timesteps == 300 and model._n_updates > 0
