"""The standard env wrapper on real envs: action rescaling, goals, success, termination vs truncation."""

from __future__ import annotations

import numpy as np
import pytest

from viac_bench.contracts.errors import UsageError
from viac_bench.core import registry
from viac_bench.envs import make_env


def test_uneven_action_bounds_map_affinely_from_unit_box() -> None:
    env = make_env(registry.get_task("dmc/quadruped-run-v1"), 0)
    env.reset()
    dm = env.env.unwrapped._env  # the dm_control env under shimmy
    low, high = dm.action_spec().minimum, dm.action_spec().maximum
    assert not np.allclose(low, -high), "quadruped's bounds are uneven: the test needs that"
    for a, expected in ((1.0, high), (-1.0, low), (0.0, (low + high) / 2), (3.0, high), (-7.0, low)):
        env.step(np.full(env.action_space.shape, a, np.float32))
        np.testing.assert_allclose(dm.physics.data.ctrl, expected, atol=1e-6)


def test_goal_conditioned_observation_layout_and_batched_reward() -> None:
    env = make_env(registry.get_task("robotics/FetchReach-v1"), 3)
    obs, info = env.reset()
    assert obs.shape == (13,) and env.goal_dim == 3 and env.goal_slice == slice(10, 13)
    np.testing.assert_array_equal(obs[env.goal_slice], info["desired_goal"])
    achieved = np.stack([info["desired_goal"], info["achieved_goal"]])
    desired = np.stack([info["desired_goal"], info["desired_goal"]])
    np.testing.assert_array_equal(env.goal_reward(achieved, desired, None), [0.0, -1.0])


def test_maze_terminates_on_success() -> None:
    env = make_env(registry.get_task("robotics/PointMaze_UMaze-v1"), 0)
    # Start in the goal cell: the first step reaches the goal.
    env.reset(options={"goal_cell": np.array([1, 1]), "reset_cell": np.array([1, 1])})
    _, reward, terminated, truncated, info = env.step(np.zeros(2, np.float32))
    assert info["success"] is True and terminated and not truncated and reward == 1.0


def test_dmc_episode_is_truncated_never_terminated() -> None:
    env = make_env(registry.get_task("dmc/cheetah-run-v1"), 0)
    env.reset()
    ends = []
    for t in range(1, 1001):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            ends.append((t, terminated, truncated))
    assert ends == [(1000, False, True)]


@pytest.mark.heavy
@pytest.mark.slow
def test_metaworld_success_is_a_bool_and_the_seed_picks_the_goal() -> None:
    spec = registry.get_task("metaworld/reach-v2")
    first = [make_env(spec, s).reset()[0] for s in (0, 0, 1)]
    np.testing.assert_array_equal(first[0], first[1])
    assert not np.array_equal(first[0], first[2])
    env = make_env(spec, 0)
    _, info = env.reset()
    assert info["success"] is False
    _, _, _, _, info = env.step(np.zeros(4, np.float32))
    assert isinstance(info["success"], bool)


def test_spaces_are_seeded_by_make() -> None:
    spec = registry.get_task("classic/Pendulum-v1")
    a, b, c = make_env(spec, 5), make_env(spec, 5), make_env(spec, 6)
    assert np.array_equal(a.action_space.sample(), b.action_space.sample())
    assert not np.array_equal(a.action_space.sample(), c.action_space.sample())


def test_make_with_a_missing_requirement_says_what_to_install() -> None:
    import dataclasses

    spec = dataclasses.replace(registry.get_task("dmc/cheetah-run-v1"), requires=("not_a_real_module_xyz",))
    with pytest.raises(
        UsageError, match=r"needs not_a_real_module_xyz.*pip install 'viac-bench-tasks\[dmc\]'"
    ):
        make_env(spec, 0)


def test_centralized_multiagent_env_concatenates_agents_in_order() -> None:
    from pettingzoo.sisl import multiwalker_v9

    env = make_env(registry.get_task("pettingzoo/multiwalker-v1"), 0)
    raw = multiwalker_v9.parallel_env(max_cycles=500)
    obs, _ = env.reset()
    raw_obs, _ = raw.reset(seed=0)
    agents = raw.possible_agents
    np.testing.assert_array_equal(obs, np.concatenate([raw_obs[a] for a in agents]))
    assert env.action_space.shape == (4 * len(agents),)
    action = np.linspace(-1, 1, env.action_space.shape[0]).astype(np.float32)
    obs, reward, terminated, truncated, info = env.step(action)
    raw_obs, raw_rewards, _, _, _ = raw.step({a: action[4 * i : 4 * i + 4] for i, a in enumerate(agents)})
    np.testing.assert_array_equal(obs, np.concatenate([raw_obs[a] for a in agents]))
    assert reward == pytest.approx(np.mean([raw_rewards[a] for a in agents]))
    assert set(info["agents"]) == set(agents)


def test_centralized_env_maps_unit_actions_onto_mpe_bounds() -> None:
    # MPE's continuous actions live in [0, 1]: the standard wrapper maps -1 -> 0 and +1 -> 1.
    env = make_env(registry.get_task("pettingzoo/simple_spread-v1"), 0)
    inner = env.env
    assert np.all(inner.action_space.low == 0.0) and np.all(inner.action_space.high == 1.0)
    assert np.all(env.action_space.low == -1.0)
    env.reset()
    env.step(-np.ones(env.action_space.shape, np.float32))  # the lowest legal action is accepted


def test_the_declared_horizon_ends_an_episode_whose_env_never_does() -> None:
    """An upstream env without a time limit (Pendulum never terminates): the episode is truncated at the
    declared horizon, and again after a reset; before, a run's evaluation on such a task never ended."""
    from dataclasses import replace

    from gymnasium.envs.classic_control.pendulum import PendulumEnv

    from viac_bench.core import registry

    spec = replace(
        registry.get_task("classic/Pendulum-v1"), builder=lambda spec, seed: PendulumEnv(), horizon=37
    )
    env = make_env(spec, 0)
    for _ in range(2):
        env.reset()
        ends = []
        for t in range(1, 100):
            _, _, terminated, truncated, _ = env.step(env.action_space.sample())
            if terminated or truncated:
                ends.append((t, terminated, truncated))
                break
        assert ends == [(37, False, True)]
    env.close()
