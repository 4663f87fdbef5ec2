"""The multi-agent task interface (viac_bench.envs.multiagent) on the real PettingZoo envs: per-agent
observations and actions as upstream has them, seeding, the masks and slots of agents that leave, the
team reward as the declared reduction, terminated apart from truncated; and its conformance check. Then
the team learner's view of it (TeamEnv) and matd3 on it: decentralized actors, centralized critics that
never read an agent out of play, the refusals, and a real run storing per-agent returns."""

from __future__ import annotations

import dataclasses
import json
import pickle
from typing import Any

import numpy as np
import pytest
import torch
from conftest import cli

from viac_bench.contracts import MULTIAGENT, TaskSpec
from viac_bench.contracts.errors import UsageError
from viac_bench.core import agentspec, registry
from viac_bench.envs import make_env, make_multiagent_env, make_team_env
from viac_bench.envs.multiagent import Team, split_team_obs, team_obs_dim
from viac_bench.testing import ConformanceError, check_multiagent_task, check_suite

SPECS, _ = registry.task_index()
MULTIAGENT_TASKS = [t for t, s in SPECS.items() if s.multiagent]


def _task(name: str, **changes: Any) -> TaskSpec:
    return dataclasses.replace(registry.get_suite("multiagent").task(name), **changes)


@pytest.mark.parametrize("task_id", MULTIAGENT_TASKS)
def test_every_registered_multiagent_task_conforms(task_id: str) -> None:
    check_multiagent_task(SPECS[task_id], seed=0, steps=50, compare=20)


def test_the_multiagent_suites_comparison_is_the_team_learners_and_the_centralized_controller() -> None:
    suite = registry.get_suite("multiagent")
    assert suite.comparison("quick") == (
        "matd3", "matd3+expectile", "matd3+bon:n=16", "masac", "itd3", "td3"
    )  # fmt: skip
    assert [agentspec.parse(a).learns_team for a in suite.comparison("smoke")] == [True] * 5 + [False]


def test_the_multiagent_suite_has_the_promised_tasks() -> None:
    suite = registry.get_suite("multiagent")
    assert {t.upstream_id for t in suite.tasks} == {
        "pettingzoo.sisl.multiwalker_v9",
        "mpe2.simple_spread_v3",
        "mpe2.simple_speaker_listener_v4",
        "mpe2.simple_reference_v3",
    }
    assert all(t.multiagent and t.team_reward == "mean" and MULTIAGENT in t.tags for t in suite.tasks)
    assert all(t.kwargs.get("continuous_actions") for t in suite.tasks if t.upstream_id.startswith("mpe2"))
    assert not any("waterworld" in t.upstream_id for t in suite.tasks)
    from viac_bench_tasks import multiagent

    assert "waterworld_v4 is left out" in (multiagent.__doc__ or ""), (
        "the suite says why, with the measurement"
    )


def test_observations_and_actions_are_upstreams_per_agent_padded_for_the_learner() -> None:
    """simple_speaker_listener's agents differ (speaker: 3 observations, 3 actions; listener: 11 and 5):
    each agent gets upstream's own observation, its [-1, 1] action is mapped onto MPE's [0, 1], and the
    learner's rows are zero-padded, with the joint observation the centralized controller sees."""
    from mpe2 import simple_speaker_listener_v4

    spec = _task("simple_speaker_listener")
    env = make_multiagent_env(spec, 3)
    raw = simple_speaker_listener_v4.parallel_env(max_cycles=25, continuous_actions=True)
    team = env.team
    assert team.agents == ("speaker_0", "listener_0") and not team.homogeneous
    assert (team.obs_dims, team.act_dims, team.obs_dim, team.act_dim) == ((3, 11), (3, 5), 11, 5)

    first = env.reset_arrays()
    raw_obs, _ = raw.reset(seed=3)
    np.testing.assert_array_equal(first.obs[0, :3], raw_obs["speaker_0"])
    np.testing.assert_array_equal(first.obs[1], raw_obs["listener_0"])
    assert not first.obs[0, 3:].any(), "padding past the speaker's 3 observations is zero"
    joint = np.concatenate([raw_obs["speaker_0"], raw_obs["listener_0"]])
    np.testing.assert_array_equal(first.joint_obs, joint)
    centralized, _ = make_env(spec, 3).reset()
    np.testing.assert_array_equal(centralized, joint)

    rng = np.random.default_rng(0)
    for _ in range(5):
        action = rng.uniform(-1, 1, (2, 5)).astype(np.float32)
        step = env.step_arrays(action)
        raw_obs, raw_rewards, _, _, _ = raw.step(
            {"speaker_0": (action[0, :3] + 1) / 2, "listener_0": (action[1] + 1) / 2}
        )
        np.testing.assert_allclose(step.obs[1], raw_obs["listener_0"], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(step.obs[0, :3], raw_obs["speaker_0"], rtol=1e-6, atol=1e-6)
        assert step.rewards == pytest.approx([raw_rewards["speaker_0"], raw_rewards["listener_0"]])
    assert env.action_space("speaker_0").shape == (3,) and env.action_space("listener_0").shape == (5,)
    assert env.observation_space("listener_0").dtype == np.float32


def test_the_joint_view_drops_the_padding_of_numpy_arrays_and_torch_tensors_alike() -> None:
    """A centralized critic's input from a batch of padded rows: every agent's own entries in agent order."""
    import torch

    team = Team(("speaker_0", "listener_0"), (3, 11), (3, 5), "mean")
    rng = np.random.default_rng(0)
    obs, act = rng.normal(size=(4, 7, 2, 11)), rng.normal(size=(4, 7, 2, 5))  # [seeds, batch, agents, dim]
    want_obs = np.concatenate([obs[..., 0, :3], obs[..., 1, :]], axis=-1)
    want_act = np.concatenate([act[..., 0, :3], act[..., 1, :]], axis=-1)
    np.testing.assert_array_equal(team.joint_obs(obs), want_obs)
    np.testing.assert_array_equal(team.joint_action(act), want_act)
    np.testing.assert_array_equal(team.joint_obs(torch.from_numpy(obs)).numpy(), want_obs)
    np.testing.assert_array_equal(team.joint_action(torch.from_numpy(act)).numpy(), want_act)
    assert (team.joint_obs_dim, team.joint_act_dim) == (14, 8)
    with pytest.raises(ValueError, match="unique"):
        Team(("a", "a"), (1, 1), (1, 1), "sum")


def test_seeding_reproduces_episodes_and_seeds_every_agents_spaces() -> None:
    spec = _task("simple_spread")

    def episode(env: Any, seed: int | None = None) -> list[np.ndarray]:
        rng = np.random.default_rng(7)
        out = [env.reset_arrays(seed=seed).obs]
        for _ in range(spec.horizon):
            out.append(env.step_arrays(rng.uniform(-1, 1, (3, 5))).obs)
        return out

    a, b, c = make_multiagent_env(spec, 0), make_multiagent_env(spec, 0), make_multiagent_env(spec, 1)
    first = episode(a)
    assert all(np.array_equal(x, y) for x, y in zip(first, episode(b), strict=True))
    assert all(np.array_equal(x, y) for x, y in zip(first, episode(a, seed=0), strict=True))
    assert not np.array_equal(first[0], episode(c)[0])
    samples = [a.action_space(agent).sample() for agent in a.possible_agents]
    again = [b.action_space(agent).sample() for agent in b.possible_agents]
    assert all(np.array_equal(x, y) for x, y in zip(samples, again, strict=True))
    assert not np.array_equal(samples[0], samples[1]), "each agent's space draws from its own stream"


def test_team_reward_is_the_declared_reduction_and_returns_are_kept_per_agent() -> None:
    """simple_reference pays each agent its own reward; the team reward is their mean (the task's
    declaration) or their sum (declared so), the centralized controller is paid the same, and the
    episode's team and per-agent returns add up its steps."""
    mean_env = make_multiagent_env(_task("simple_reference"), 0)
    sum_env = make_multiagent_env(_task("simple_reference", team_reward="sum"), 0)
    centralized = make_env(_task("simple_reference"), 0)
    for env in (mean_env, sum_env):
        env.reset_arrays()
    centralized.reset()
    rng = np.random.default_rng(1)
    per_agent, team, differed = np.zeros(2), 0.0, False
    for _ in range(25):
        action = rng.uniform(-1, 1, (2, 15)).astype(np.float32)
        m, s = mean_env.step_arrays(action), sum_env.step_arrays(action)
        _, c_reward, _, _, _ = centralized.step(action.reshape(-1))
        np.testing.assert_array_equal(m.rewards, s.rewards)
        assert m.reward == pytest.approx(m.rewards.mean()) and s.reward == pytest.approx(s.rewards.sum())
        assert c_reward == pytest.approx(m.reward)
        differed |= bool(m.rewards[0] != m.rewards[1])
        per_agent += m.rewards
        team += m.reward
    assert differed, "simple_reference's agents are paid apart: the reduction is exercised"
    np.testing.assert_allclose(mean_env.agent_returns, per_agent)
    assert mean_env.episode_return == pytest.approx(team)
    assert sum_env.episode_return == pytest.approx(per_agent.sum())
    mean_env.reset_arrays()
    assert mean_env.episode_return == 0.0 and not mean_env.agent_returns.any()


def test_mpe_episodes_end_truncated_at_the_horizon() -> None:
    spec = _task("simple_spread")
    env = make_multiagent_env(spec, 0)
    env.reset_arrays()
    for t in range(1, spec.horizon + 1):
        step = env.step_arrays(np.zeros((3, 5), np.float32))
        if t < spec.horizon:
            assert step.alive.all() and not (step.terminated or step.truncated)
    assert step.truncated and not step.terminated
    assert step.truncations.all() and not step.terminations.any() and not step.alive.any()
    assert env.agents == []


def test_a_falling_walker_terminates_the_whole_team() -> None:
    """multiwalker as declared: when one walker falls, every walker is done (terminated, not truncated)."""
    env = make_multiagent_env(_task("multiwalker"), 0)
    env.reset_arrays()
    rng = np.random.default_rng(0)
    for _ in range(500):
        step = env.step_arrays(rng.uniform(-1, 1, (3, 4)))
        if step.terminated or step.truncated:
            break
    assert step.terminated and not step.truncated
    assert step.terminations.all() and step.acted.all() and not step.alive.any()
    assert env.episode_return < -50, "the fall's penalty is paid"


def test_a_walker_that_leaves_is_masked_and_its_slot_holds_zeros() -> None:
    """multiwalker with a fallen walker removed and the others walking on (`terminate_on_fall=False`,
    `remove_on_fall=True`): the step where it falls gives its final observation, reward and termination;
    afterwards it is out of both masks, its row, reward and flags are zeros, the garbage in its action row
    is never used, and the team reward is the mean over the walkers still acting."""
    spec = _task("multiwalker", kwargs={"terminate_on_fall": False, "remove_on_fall": True})
    env = make_multiagent_env(spec, 0)
    env.reset_arrays()
    rng = np.random.default_rng(0)
    fell = None
    for _ in range(spec.horizon):
        step = env.step_arrays(rng.uniform(-1, 1, (3, 4)))
        if step.terminations.any() and step.alive.any():
            fell = step
            break
        assert not (step.terminated or step.truncated), "no walker fell before the episode ended"
    assert fell is not None, "no walker fell under these seeded actions"
    (gone,) = np.flatnonzero(fell.terminations)
    assert fell.acted.all() and not fell.alive[gone] and fell.alive.sum() == 2
    assert fell.obs[gone].any(), "the step where it falls carries its final observation"
    assert not (fell.terminated or fell.truncated), "the team goes on"
    assert env.agents == [a for i, a in enumerate(env.possible_agents) if i != gone]

    action = rng.uniform(-1, 1, (3, 4)).astype(np.float32)
    action[gone] = np.nan
    after = env.step_arrays(action)
    assert not after.acted[gone] and not after.alive[gone] and after.acted.sum() == 2
    assert not after.obs[gone].any() and after.rewards[gone] == 0.0
    assert not (after.terminations[gone] or after.truncations[gone])
    assert np.all(np.isfinite(after.obs)), "the NaN action of the walker that left never reached upstream"
    assert after.reward == pytest.approx(after.rewards[after.acted].mean())
    width = env.team.obs_dims[gone]  # the walkers are alike: each holds 31 entries of the joint observation
    assert not after.joint_obs[gone * width : (gone + 1) * width].any()
    with pytest.raises(ValueError, match="unknown agents"):
        env.step({"walker_9": np.zeros(4)} | {a: np.zeros(4) for a in env.agents})
    with pytest.raises(ValueError, match="none for"):
        env.step({})
    # PettingZoo's dict API: the agent that left is absent, an action for it is ignored
    before = set(env.agents)
    obs, rewards, terms, truncs, _ = env.step({a: np.zeros(4) for a in env.possible_agents})
    assert set(obs) == set(rewards) == set(terms) == set(truncs) == before
    assert env.possible_agents[gone] not in before


def test_a_spec_declares_its_team_reward() -> None:
    spec = _task("simple_spread")
    assert pickle.loads(pickle.dumps(spec)).team_reward == "mean"
    with pytest.raises(ValueError, match="team_reward must be one of sum, mean"):
        _task("simple_spread", team_reward="max")
    with pytest.raises(ValueError, match="needs the 'multiagent' tag"):
        _task("simple_spread", tags=frozenset())
    single = registry.get_task("classic/Pendulum-v1")
    assert not single.multiagent and single.team_reward is None
    with pytest.raises(UsageError, match="is not multi-agent"):
        make_multiagent_env(single, 0)


# --- the check can fail: broken multi-agent tasks are caught -------------------------------------------


def _long_spread(spec: TaskSpec, seed: int) -> Any:
    from mpe2 import simple_spread_v3

    return simple_spread_v3.parallel_env(max_cycles=spec.horizon + 5, continuous_actions=True)


class _IgnoresSeeds:
    """A broken parallel env: every reset draws a fresh seed, whatever it is given."""

    def __init__(self, env: Any) -> None:
        self.env = env

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        return self.env.reset(seed=int(np.random.SeedSequence().generate_state(1)[0]), options=options)


def _unseeded_spread(spec: TaskSpec, seed: int) -> Any:
    from mpe2 import simple_spread_v3

    return _IgnoresSeeds(simple_spread_v3.parallel_env(max_cycles=spec.horizon, continuous_actions=True))


def test_the_check_catches_a_wrong_horizon_and_ignored_seeds() -> None:
    with pytest.raises(ConformanceError, match="no episode end within the declared horizon 25"):
        check_multiagent_task(_task("simple_spread", builder=_long_spread), steps=10, compare=5)
    with pytest.raises(ConformanceError, match="seed 0 twice gave different observations"):
        check_multiagent_task(_task("simple_spread", builder=_unseeded_spread), steps=10, compare=5)
    with pytest.raises(ConformanceError, match="is not multi-agent"):
        check_multiagent_task(registry.get_task("classic/Pendulum-v1"))


def test_check_suite_checks_the_multiagent_form_too() -> None:
    suite = registry.get_suite("multiagent")
    broken = dataclasses.replace(suite, tasks=(_task("simple_spread", builder=_long_spread),))
    with pytest.raises(ConformanceError, match="breaks the multi-agent task interface"):
        check_suite(broken, steps=10, compare=5)


# --- the team learner's view (TeamEnv) and matd3 -----------------------------------------------------------


def test_team_env_lays_out_every_agents_row_the_in_play_mask_and_the_team_reward() -> None:
    """simple_speaker_listener (agents of different sizes) as a team learner steps it: the observation is
    the interface's padded rows then the in-play mask, an action row reaches its agent (padding ignored),
    the reward is the team's and each agent's is in the info; `make_team(seed)` fixes the episode."""
    spec = _task("simple_speaker_listener")
    env, ref = make_team_env(spec, 4), make_multiagent_env(spec, 4)
    team = env.team
    assert env.observation_space.shape == (team_obs_dim(team),) == (2 * 11 + 2,)
    assert env.action_space.shape == (2 * 5,)
    obs, _ = env.reset()
    first = ref.reset_arrays()
    rows, in_play = split_team_obs(team, obs)
    assert np.array_equal(rows, first.obs) and np.array_equal(in_play, [1.0, 1.0])
    rng = np.random.default_rng(0)
    for _ in range(spec.horizon):
        action = rng.uniform(-1, 1, (2, 5)).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(action.reshape(-1))
        step = ref.step_arrays(action)
        rows, in_play = split_team_obs(team, obs)
        assert np.array_equal(rows, step.obs) and np.array_equal(in_play, [1.0, 1.0])
        assert reward == step.reward == pytest.approx(info["agent_rewards"].mean())
        assert np.array_equal(info["agent_rewards"], step.rewards)
        assert (terminated, truncated) == (step.terminated, step.truncated)
        if terminated or truncated:
            break
    assert truncated and not terminated
    assert np.array_equal(make_team_env(spec, 4).reset()[0], env.reset(seed=4)[0])


def test_team_env_takes_a_terminated_agent_out_of_play() -> None:
    """multiwalker: when a walker falls the team is terminated and the walkers that terminated leave play
    (nothing to bootstrap from), while a time-limit truncation keeps every agent in play."""
    env = make_team_env(_task("multiwalker"), 0)
    env.reset()
    rng = np.random.default_rng(0)
    for _ in range(500):
        obs, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 12).astype(np.float32))
        if terminated or truncated:
            break
    assert terminated
    assert not split_team_obs(env.team, obs)[1].any()
    spread = make_team_env(_task("simple_spread"), 0)
    spread.reset()
    for _ in range(25):
        obs, _, terminated, truncated, _ = spread.step(np.zeros(15, np.float32))
    assert truncated and not terminated and split_team_obs(spread.team, obs)[1].all()


HOMOGENEOUS = Team(("a", "b", "c"), (4, 4, 4), (2, 2, 2), "mean")


@pytest.mark.parametrize("share", [True, False])
def test_matd3_actors_are_decentralized(share: bool) -> None:
    """Each agent's action depends on its own observation row only: changing another agent's row, or the
    in-play mask, leaves it alone; with `share` the agents differ only by their one-hot id."""
    agent = agentspec.parse(f"matd3:share={str(share).lower()}").build(15, 6, 0, team=HOMOGENEOUS)
    assert agent.share is share
    rng = np.random.default_rng(0)
    obs = np.concatenate([rng.standard_normal(12), np.ones(3)]).astype(np.float32)
    base = agent.act(obs, explore=False).reshape(3, 2)
    other = obs.copy()
    other[4:8] += 1.0  # agent b's row
    other[-1] = 0.0  # agent c out of play
    moved = agent.act(other, explore=False).reshape(3, 2)
    assert np.array_equal(moved[0], base[0]) and not np.allclose(moved[1], base[1])
    same_rows = np.concatenate([np.tile(obs[:4], 3), np.ones(3)]).astype(np.float32)
    acts = agent.act(same_rows, explore=False).reshape(3, 2)
    assert not np.allclose(acts[0], acts[1]), "an agent's id (shared) or its own actor tells agents apart"


def test_matd3_critics_see_the_team_and_never_an_agent_out_of_play() -> None:
    """The centralized critics read every agent in play (observation and action) and nothing of an agent
    out of play: its action row (garbage, say) does not move Q."""
    agent = agentspec.parse("matd3").build(15, 6, 0, team=HOMOGENEOUS)
    rng = np.random.default_rng(1)
    obs = np.concatenate([rng.standard_normal(12), [1.0, 1.0, 0.0]]).astype(np.float32)
    obs[8:12] = 0.0  # c's row, as TeamEnv leaves it
    action = rng.uniform(-1, 1, 6).astype(np.float32)
    q = agent.q_value(obs[None], action[None])
    for agent_index, changes in ((0, True), (1, True), (2, False)):
        other = action.copy()
        other[2 * agent_index : 2 * agent_index + 2] = [0.9, -0.9]
        assert (agent.q_value(obs[None], other[None]) != q).item() is changes, agent_index
    other_obs = obs.copy()
    other_obs[0] += 1.0
    assert agent.q_value(other_obs[None], action[None]) != q


def test_matd3_refuses_sharing_across_agents_of_different_sizes() -> None:
    team = make_team_env(_task("simple_speaker_listener"), 0).team
    assert not agentspec.parse("matd3").build(team_obs_dim(team), 10, 0, team=team).share
    with pytest.raises(UsageError, match=r"share=true needs agents of equal .* use share=false"):
        agentspec.parse("matd3:share=true").build(team_obs_dim(team), 10, 0, team=team)
    with pytest.raises(UsageError, match="runs on multi-agent tasks only"):
        agentspec.parse("matd3").build(15, 6, 0)


@pytest.mark.slow
def test_a_team_learner_on_a_single_agent_task_is_refused_before_anything_runs(tmp_path) -> None:
    store = tmp_path / "s.db"
    proc = cli(
        "run",
        "--suite",
        "classic",
        "--tasks",
        "Pendulum",
        "--agents",
        "td3",
        "matd3+bon:n=4",
        "--steps",
        "1000",
        "--store",
        str(store),
    )
    assert proc.returncode == 2
    (line,) = proc.stderr.strip().splitlines()
    assert "matd3+bon:n=4 cannot run on classic/Pendulum-v1" in line and "single-agent task" in line
    assert "td3" in line.split("single-agent algorithm")[1]
    assert not store.exists()


@pytest.mark.slow
def test_matd3_and_the_centralized_controller_run_a_multiagent_task_and_store_per_agent_returns(tmp_path):
    """The real CLI: matd3 (its TeamEnv) and td3 (the centralized controller) on simple_spread; every
    evaluation keeps the team return and each agent's, exported by `viac-bench results`."""
    store = tmp_path / "m.db"
    proc = cli(
        "run",
        "--suite",
        "multiagent",
        "--tasks",
        "simple_spread",
        "--agents",
        "matd3:hidden=32x32",
        "td3:hidden=32x32",
        "--steps",
        "300",
        "--eval-every",
        "150",
        "--eval-episodes",
        "2",
        "--learning-starts",
        "100",
        "--seeds",
        "1",
        "--store",
        str(store),
        "--no-probe",
    )
    assert proc.returncode == 0, proc.stderr
    rows = json.loads(cli("results", "--store", str(store), "--format", "json").stdout)
    assert {(r["agent"], r["step"]) for r in rows} == {
        (a, s) for a in ("matd3:hidden=32x32", "td3:hidden=32x32") for s in (150, 300)
    }
    for r in rows:
        if r["agent"].startswith("matd3"):
            per_agent = np.array(r["agent_returns"])
            assert per_agent.shape == (2, 3)
            assert np.mean(per_agent.mean(axis=1)) == pytest.approx(r["return_mean"])
        else:
            assert r["agent_returns"] is None
    # The leaderboard lists the centralized controller as its own agent, marked and explained.
    board = cli("leaderboard", "--store", str(store), "--format", "markdown")
    assert board.returncode == 0, board.stderr
    rows = [line for line in board.stdout.splitlines() if line.startswith("| ")]
    assert any("| td3:hidden=32x32 (centralized) |" in line for line in rows)
    assert any("| matd3:hidden=32x32 |" in line for line in rows)
    assert "(centralized): a single-agent algorithm as one controller of the whole team" in board.stdout


def test_masacs_team_log_probability_counts_own_entries_of_agents_in_play() -> None:
    """The team policy's log-probability sums each agent's own action entries (not the padding) of the
    agents in play, and the temperature aims at minus the team's own action entries."""
    team = Team(("speaker", "listener"), (3, 11), (3, 5), "mean")
    agent = agentspec.parse("masac").build(team_obs_dim(team), 10, 0, team=team)
    assert agent.target_entropy == -8.0 and not agent.share
    obs = torch.zeros(1, 4, team_obs_dim(team))
    obs[..., -2:] = torch.tensor([[1.0, 1.0], [1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    counted = agent._sum_actions(torch.ones(1, 4, 10), obs)
    assert counted.tolist() == [[8.0, 3.0, 5.0, 0.0]]
    samples = agent._sum_actions(torch.ones(1, 7, 4, 10), obs)  # n samples per state
    assert samples.shape == (1, 7, 4) and torch.equal(samples[:, 3], counted)
    _, logp = agent._sample(agent.actor.params(), obs[:, :1])
    assert torch.isfinite(logp).all()


# --- the independent learners: itd3, isac -----------------------------------------------------------------


def _rows(n: int, *shape: int, seed: int = 0) -> torch.Tensor:
    """Random agent-leading rows [S=1, n, *shape]."""
    return torch.randn(1, n, *shape, generator=torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("spec", ["itd3", "itd3:share=false", "isac:share=false"])
def test_independent_critics_read_their_own_agent_only(spec: str) -> None:
    """Agent i's twin critics read agent i's observation and action rows and nothing of the other agents:
    changing agent b's rows moves b's Q alone."""
    agent = agentspec.parse(spec).build(15, 6, 0, team=HOMOGENEOUS)
    obs, action = _rows(3, 8, 4), _rows(3, 8, 2, seed=1).tanh()  # [S=1, n=3, B=8, *]
    q = agent.critic(obs, action)
    assert q.shape == (2, 1, 3, 8)
    moved_obs, moved_action = obs.clone(), action.clone()
    moved_obs[:, 1] += 1.0
    moved_action[:, 1] *= -1.0
    for changed in (agent.critic(moved_obs, action), agent.critic(obs, moved_action)):
        assert torch.equal(changed[:, :, [0, 2]], q[:, :, [0, 2]])
        assert not torch.allclose(changed[:, :, 1], q[:, :, 1])


@pytest.mark.parametrize("op", ["none", "bon:n=8", "pg:k=1"])
def test_each_agents_bootstrap_is_from_its_own_next_observation(op: str) -> None:
    """The operators see each agent as one more leading axis (`value_batch`): the bootstrap V_i(s') of
    agent i (its own target action, the best of n by i's critics, or i's improved actor copy) moves with
    agent i's next observation only. TD3's target noise is drawn per call, so it is switched off here."""
    agent = agentspec.parse(f"itd3:share=false,target_noise=0+{op}").build(15, 6, 0, team=HOMOGENEOUS)
    batch = _team_batch([1.0, 1.0, 1.0], [1.0, 1.0, 1.0])
    seen = agent.value_batch(batch)
    value = agent.operator.next_value(agent, seen)
    assert value.shape == seen.reward.shape == (1, 3, 32)
    moved = batch.next_obs.clone()
    moved[:, 8:12] += 1.0  # agent c's row
    other = agent.operator.next_value(agent, agent.value_batch(dataclasses.replace(batch, next_obs=moved)))
    if op == "pg:k=1":  # the improved copy is trained on the states s, which did not change
        assert torch.allclose(other[:, :2], value[:, :2], atol=1e-6)
    else:
        assert torch.equal(other[:, :2], value[:, :2])
    assert not torch.allclose(other[:, 2], value[:, 2])


def _team_batch(in_play: list[float], next_in_play: list[float], size: int = 32) -> Any:
    """A batch of TeamEnv observations of HOMOGENEOUS with the given masks at s and s'."""
    from viac_bench.contracts import Batch

    g = torch.Generator().manual_seed(3)

    def obs(mask: list[float]) -> torch.Tensor:
        rows = torch.randn(size, 3, 4, generator=g) * torch.tensor(mask).reshape(1, 3, 1)
        return torch.cat([rows.flatten(-2), torch.tensor(mask).expand(size, 3)], dim=-1)

    zeros = torch.zeros(size)
    action = torch.rand(size, 6, generator=g) * 2 - 1
    return Batch(obs(in_play), action, torch.randn(size, generator=g), obs(next_in_play), zeros, zeros)


@pytest.mark.parametrize("algo", ["itd3", "isac"])
def test_an_agent_out_of_play_feeds_no_loss(algo: str) -> None:
    """Agent c out of play at every state of the batch: two updates (td3's delayed actor step included)
    move agents a's and b's own actor and critics and leave c's exactly as they were."""
    agent = agentspec.parse(f"{algo}:share=false").build(15, 6, 0, team=HOMOGENEOUS)
    before = [p.detach().clone() for p in (*agent.actor.params(), *agent.critic.net.params())]
    for _ in range(2):
        agent.update(_team_batch([1.0, 1.0, 0.0], [1.0, 1.0, 0.0]))
    after = [*agent.actor.params(), *agent.critic.net.params()]
    for b, a in zip(before, after, strict=True):
        members = a.shape[0] // 3  # per agent: 1 (actor) or 2 critics x 1 seed, agent-major within a critic
        agents = a.detach().reshape(-1, 3, *a.shape[1:]) if members == 2 else a.detach().unsqueeze(0)
        old = b.reshape(agents.shape)
        assert torch.equal(agents[:, 2], old[:, 2])
        assert not torch.equal(agents[:, 0], old[:, 0]) and not torch.equal(agents[:, 1], old[:, 1])


@pytest.mark.parametrize("algo", ["itd3", "isac"])
def test_an_independent_learner_keeps_nothing_of_an_update_on_itself(algo: str) -> None:
    """What an update's losses read of its batch (the agents in play) travels with the batch: updating sets
    no attribute of the learner beyond its update count."""
    agent = agentspec.parse(f"{algo}+pg").build(15, 6, 0, team=HOMOGENEOUS)
    before = dict(vars(agent))
    agent.update(_team_batch([1.0, 0.0, 1.0], [1.0, 1.0, 1.0]))
    changed = {k for k, v in vars(agent).items() if k not in before or before[k] is not v}
    assert changed <= {"updates", "alpha"}, changed  # sac's temperature of the update, not of its batch


def test_pg_improves_each_agents_copy_on_its_rows_in_play_only() -> None:
    """The operator's improvement loss, through the value model of an update's batch, leaves out the rows
    of agents out of play at the batch's states (agent c here): whatever they hold moves nothing. The
    agent itself, asked without a batch, counts every row."""
    agent = agentspec.parse("itd3:share=false+pg").build(15, 6, 0, team=HOMOGENEOUS)
    batch = agent.value_batch(_team_batch([1.0, 1.0, 0.0], [1.0, 1.0, 1.0]))
    model, policy = agent._value_model(batch), agent.improvement_params()
    moved = batch.obs.clone()
    moved[:, 2] += 5.0  # agent c's rows
    assert torch.equal(model.improvement_loss(policy, moved), model.improvement_loss(policy, batch.obs))
    assert agent.improvement_loss(policy, moved) != agent.improvement_loss(policy, batch.obs)


def test_an_agent_leaving_at_the_next_state_bootstraps_nothing() -> None:
    """With no team termination, the agent whose row is out of play at s' has target = reward: what the
    critic step's target is made of, agent by agent."""
    agent = agentspec.parse("itd3").build(15, 6, 0, team=HOMOGENEOUS)
    b = agent.value_batch(_team_batch([1.0, 1.0, 1.0], [1.0, 0.0, 1.0]))
    assert b.obs.shape == (1, 3, 32, 4) and b.action.shape == (1, 3, 32, 2) and b.reward.shape == (1, 3, 32)
    assert b.terminated[:, 1].eq(1.0).all() and b.terminated[:, [0, 2]].eq(0.0).all()


def test_independent_q_value_is_the_mean_of_the_agents_in_play() -> None:
    agent = agentspec.parse("itd3").build(15, 6, 0, team=HOMOGENEOUS)
    b = _team_batch([1.0, 0.0, 1.0], [1.0, 1.0, 1.0], size=5)
    q = agent.q_value(b.obs.numpy(), b.action.numpy())
    rows = split_team_obs(HOMOGENEOUS, b.obs)[0].movedim(-2, 0).unsqueeze(0)  # [1, 3, 5, 4]
    per_agent = agent.critic(rows, b.action.reshape(5, 3, 2).movedim(-2, 0).unsqueeze(0)).min(dim=0).values
    assert q.shape == (5,)
    assert np.allclose(q, per_agent[0, [0, 2]].mean(dim=0).detach().numpy(), atol=1e-6)


def test_isac_log_probability_and_entropy_target_are_each_agents_own() -> None:
    """Agents of different sizes: each agent's log-probability sums its own action entries (not the
    padding), and the temperature aims at -|A_i| per agent (the team's mean reads -4)."""
    team = Team(("speaker", "listener"), (3, 11), (3, 5), "mean")
    agent = agentspec.parse("isac").build(team_obs_dim(team), 10, 0, team=team)
    assert not agent.share and agent.target_entropy == -4.0
    counted = agent._sum_actions(torch.ones(1, 2, 4, 5), torch.zeros(1, 2, 4, 11))
    assert counted.tolist() == [[[3.0] * 4, [5.0] * 4]]
    assert agent._sum_actions(torch.ones(1, 2, 7, 4, 5), torch.zeros(1, 2, 4, 11)).shape == (1, 2, 7, 4)


# --- observation bounds: upstream's where upstream declares them --------------------------------------------


class _Bounded(_IgnoresSeeds):
    """simple_speaker_listener with finite observation bounds (its observations clipped into them): the
    speaker's [0.5, 2] holds no 0, the listener's is [-3, 3]. MPE itself declares infinite bounds."""

    BOUNDS = {"speaker_0": (0.5, 2.0), "listener_0": (-3.0, 3.0)}

    def observation_space(self, agent: str) -> Any:
        import gymnasium as gym

        low, high = self.BOUNDS[agent]
        return gym.spaces.Box(low, high, self.env.observation_space(agent).shape, np.float32)

    def _clip(self, obs: dict[str, Any]) -> dict[str, Any]:
        return {a: np.clip(o, *self.BOUNDS[a]).astype(np.float32) for a, o in obs.items()}

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        obs, infos = self.env.reset(seed=seed, options=options)
        return self._clip(obs), infos

    def step(self, actions: dict[str, Any]) -> Any:
        obs, *rest = self.env.step(actions)
        return self._clip(obs), *rest


def _bounded_speaker_listener(spec: TaskSpec, seed: int) -> Any:
    from mpe2 import simple_speaker_listener_v4

    return _Bounded(simple_speaker_listener_v4.parallel_env(max_cycles=spec.horizon, continuous_actions=True))


def test_upstream_observation_bounds_are_kept_in_every_form_and_no_checker_warns() -> None:
    """Each agent's space keeps upstream's bounds; the centralized and the team observation hold them, widened
    to 0 where an agent out of play contributes zeros, the team's padding [0, 0] and its mask [0, 1]; what
    the envs return lies within; Gymnasium's and PettingZoo's checkers warn of no infinite bound."""
    import warnings

    from gymnasium.utils.env_checker import check_space_limit
    from pettingzoo.test import parallel_api_test

    spec = _task("simple_speaker_listener", builder=_bounded_speaker_listener)
    ma = make_multiagent_env(spec, 0)
    for agent, (low, high) in _Bounded.BOUNDS.items():
        space = ma.observation_space(agent)
        assert np.all(space.low == np.float32(low)) and np.all(space.high == np.float32(high)), space
    centralized, team = make_env(spec, 0), make_team_env(spec, 0)
    speaker = slice(0, 3)  # the speaker's 3 entries come first in both forms
    assert np.all(centralized.observation_space.low[speaker] == 0.0)  # [0.5, 2] widened to hold 0
    assert np.all(centralized.observation_space.high[speaker] == 2.0)
    assert np.all(centralized.observation_space.low[3:] == -3.0)
    t_low, t_high = team.observation_space.low, team.observation_space.high
    assert np.all(t_low[3:11] == 0.0) and np.all(t_high[3:11] == 0.0), "the speaker's padding"
    assert np.all(t_low[22:] == 0.0) and np.all(t_high[22:] == 1.0), "the in-play mask"
    for env in (centralized, team):
        obs, _ = env.reset(seed=0)
        for _ in range(30):
            assert env.observation_space.contains(obs), obs
            obs, *_ = env.step(env.action_space.sample())
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        for space in (*map(ma.observation_space, ma.possible_agents), centralized.observation_space):
            check_space_limit(space, "observation")
        check_space_limit(team.observation_space, "observation")
        parallel_api_test(make_multiagent_env(spec, 0), num_cycles=20)
    assert not [w for w in seen if "infinity" in str(w.message) or "bound" in str(w.message)], [
        str(w.message) for w in seen
    ]
