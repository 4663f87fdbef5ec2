"""Hindsight relabeling: spec parsing, the goal-row function on hand-made buffers (episode boundaries, the
unfinished episode, ring overwrite), rewards from the env's own compute_reward, terminated handling, exact
resume, run keys and labels, and the CLI's errors."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from conftest import REPO, cli

from viac_bench.contracts import GOAL_CONDITIONED, Budget, TaskSpec
from viac_bench.contracts.errors import UsageError
from viac_bench.core import agentspec, registry
from viac_bench.envs import make_env
from viac_bench.learning import her
from viac_bench.learning.buffer import ReplayBuffer
from viac_bench.run import loop, plan

FETCH = "robotics/FetchReach-v1"
#: Exact resume does not depend on the networks' width: small ones keep the runs short.
SMALL_TD3 = "td3:hidden=32x32"


# --- specs ------------------------------------------------------------------------------------------


def test_spec_parsing_canonical_strings_and_labels() -> None:
    assert her.parse(None) is None and her.parse("none") is None and her.parse(" None ") is None
    assert her.parse("future") == her.HerSpec("future", 4) == her.parse("future:k=4")
    assert her.canonical("future:k=4") == "future" and her.canonical("final:k=8") == "final:k=8"
    assert her.parse("episode:k=1").relabel_fraction == 0.5
    assert her.parse("future").relabeled(256) == 204  # int(256 * 4 / 5)
    assert her.label_suffix("future:k=4") == "/her"
    assert her.label_suffix("future:k=8") == "/her:future:k=8"
    assert her.label_suffix("final") == "/her:final" and her.label_suffix(None) == ""


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        (
            "futur",
            "unknown HER strategy 'futur' in --her 'futur'; valid: episode, final, future, none; "
            "did you mean: future?",
        ),
        ("future:k=0", "k=0 is out of range: k must be >= 1"),
        ("future:k=two", "k='two' is not an integer"),
        ("future:n=4", "unknown HER option 'n'; valid: k"),
        ("future:", "must be followed by k=INT"),
        ("future:k", "'k' is not KEY=VALUE"),
    ],
)
def test_bad_specs_are_one_line_errors(spec: str, message: str) -> None:
    with pytest.raises(UsageError) as err:
        her.parse(spec)
    assert message in str(err.value) and "\n" not in str(err.value)


# --- the pure goal-row function ----------------------------------------------------------------------


def _fill(buf: ReplayBuffer, lengths: list[int], last_open: int = 0) -> None:
    """Episodes of the given lengths (each ends truncated), then `last_open` steps of an unfinished one.
    Row values: obs[0] = global write index; achieved goal = (episode, step) of that row."""
    i = 0
    for e, n in enumerate([*lengths, last_open]):
        for s in range(n):
            done = e < len(lengths) and s == n - 1
            g = np.array([e, s], np.float32)
            buf.add(np.full(3, i), np.zeros(1), 0.0, np.full(3, i), False, done, g, np.zeros(2))
            i += 1


def _rows(buf: ReplayBuffer, strategy: str, rows: list[int], u: float) -> list[int]:
    ep, st = buf.bookkeeping()
    out = her.goal_rows(
        strategy, np.array(rows), ep, st, buf.ptr, buf.size, buf.capacity, np.full(len(rows), u)
    )
    return out.tolist()


def test_goal_rows_by_hand_at_episode_boundaries_and_in_the_unfinished_episode() -> None:
    buf = ReplayBuffer(3, 1, 20, goal_dim=2)
    _fill(buf, [3, 2], last_open=2)  # rows 0-2: episode 0; 3-4: episode 1; 5-6: episode 2 (still open)
    rows = [0, 1, 2, 3, 4, 5, 6]
    # future: a row in [t, last row of t's episode]; u = 0 picks t itself (ag(s_{t+1})), u -> 1 the last
    assert _rows(buf, "future", rows, 0.0) == [0, 1, 2, 3, 4, 5, 6]
    assert _rows(buf, "future", rows, 0.999) == [2, 2, 2, 4, 4, 6, 6]
    assert _rows(buf, "future", [0], 0.5) == [1]  # floor(0.5 * 3) = 1 -> row 0 + 1
    # final: the episode's last row; for the open episode, the last row written so far
    assert _rows(buf, "final", rows, 0.3) == [2, 2, 2, 4, 4, 6, 6]
    # episode: any row of the episode
    assert _rows(buf, "episode", rows, 0.0) == [0, 0, 0, 3, 3, 5, 5]
    assert _rows(buf, "episode", rows, 0.999) == [2, 2, 2, 4, 4, 6, 6]
    # the open episode's future grows as it is written
    _fill_more = np.array([2, 2], np.float32)
    buf.add(np.zeros(3), np.zeros(1), 0.0, np.zeros(3), False, False, _fill_more, np.zeros(2))
    assert _rows(buf, "future", [5], 0.999) == [7]


def test_an_episode_whose_start_was_overwritten_yields_only_its_own_goals() -> None:
    buf = ReplayBuffer(3, 1, 5, goal_dim=2)
    _fill(buf, [4], last_open=3)
    # 7 writes into 5 rows: episode 0 (steps 0-3) at rows 0-3, then episode 1 (steps 0-2) at rows 4, 0, 1.
    ep, st = buf.bookkeeping()
    assert buf.ptr == 2 and ep.tolist() == [1, 1, 0, 0, 1] and st.tolist() == [1, 2, 2, 3, 0]
    # row 2 is episode 0's step 2; its step 0 would be row 0, now episode 1's: the first surviving row is 2
    assert _rows(buf, "episode", [2, 3], 0.0) == [2, 2]
    assert _rows(buf, "final", [2, 3], 0.0) == [3, 3]
    # episode 1 wraps around the ring: rows 4 -> 0 -> 1
    assert _rows(buf, "future", [4], 0.999) == [1] and _rows(buf, "future", [4], 0.5) == [0]
    assert _rows(buf, "episode", [1], 0.0) == [4] and _rows(buf, "final", [4], 0.0) == [1]


@pytest.mark.parametrize("strategy", her.STRATEGIES)
def test_no_goal_ever_comes_from_another_episode(strategy: str) -> None:
    rng = np.random.default_rng(0)
    for capacity in (7, 16, 50):
        buf = ReplayBuffer(3, 1, capacity, goal_dim=2)
        lengths = rng.integers(1, 9, size=12).tolist()
        _fill(buf, lengths, last_open=int(rng.integers(0, 5)))
        rows = np.arange(buf.size)
        ep, st = buf.bookkeeping()
        for u in (0.0, 0.25, 0.5, 0.75, 0.999999):
            got = np.array(_rows(buf, strategy, rows.tolist(), u))
            assert np.all(ep[got] == ep[rows])
            if strategy == "future":
                assert np.all(st[got] >= st[rows])
            if strategy == "final":  # the episode's latest stored step
                assert all(st[g] == st[ep == ep[r]].max() for g, r in zip(got, rows, strict=True))
        # every row of the future is reachable
        for r in rows:
            hits = set(_rows(buf, "future", [int(r)] * 200, 0.0)) | {
                _rows(buf, "future", [int(r)], float(x))[0] for x in np.linspace(0, 0.9999, 64)
            }
            same = {int(j) for j in np.flatnonzero(ep[: buf.size] == ep[r]) if st[j] >= st[r]}
            assert hits == same


# --- the sampler on hand-made data ------------------------------------------------------------------


def _reward(achieved: np.ndarray, goal: np.ndarray, info: object) -> np.ndarray:
    return -(np.linalg.norm(achieved - goal, axis=-1) > 0.5).astype(np.float32)


def test_sampler_relabels_obs_next_obs_and_reward_and_keeps_the_rest() -> None:
    buf = ReplayBuffer(4, 1, 10, seed=0, goal_dim=2)
    # one episode of 4 steps on the line: obs = (x, 0, goal); achieved after step t = (t + 1, 0); goal (9, 9)
    for t in range(4):
        o = np.array([t, 0, 9, 9], np.float32)
        o2 = np.array([t + 1, 0, 9, 9], np.float32)
        buf.add(o, np.array([t]), -1.0, o2, False, t == 3, np.array([t + 1, 0.0]), np.array([9.0, 9.0]))
    sampler = her.HindsightSampler(her.parse("future"), buf, slice(2, 4), _reward, seed=1)
    idx = torch.tensor([0, 1, 2, 3, 0, 1])
    plain, b = buf.batch(idx), sampler.relabel(idx, 4)
    new_goal = b.obs[:4, 2:]
    assert torch.equal(b.next_obs[:4, 2:], new_goal)
    achieved, _ = buf.goals(idx[:4])
    # each new goal is the achieved goal of a step at or after the row's own, same episode
    assert all(int(new_goal[i, 0]) >= int(achieved[i, 0]) and new_goal[i, 1] == 0 for i in range(4))
    assert torch.equal(b.reward[:4], torch.from_numpy(_reward(achieved.numpy(), new_goal.numpy(), None)))
    # the observation part, the actions, the flags and the unrelabeled rows are as stored
    assert torch.equal(b.obs[:, :2], plain.obs[:, :2]) and torch.equal(b.action, plain.action)
    assert torch.equal(b.truncated, plain.truncated) and torch.equal(b.terminated, plain.terminated)
    assert torch.equal(b.obs[4:], plain.obs[4:]) and torch.equal(b.reward[4:], plain.reward[4:])
    # the last row relabeled with its own outcome is a success: reward 0
    assert b.reward[3] == 0.0


def test_terminated_is_recomputed_only_when_the_task_terminates_on_success() -> None:
    buf = ReplayBuffer(4, 1, 10, seed=0, goal_dim=2)
    for t in range(3):  # terminal at the last step, as a maze episode that reached its goal
        o, o2 = np.array([t, 0, 3, 0], np.float32), np.array([t + 1, 0, 3, 0], np.float32)
        buf.add(o, np.zeros(1), float(t == 2), o2, t == 2, False, np.array([t + 1, 0.0]), np.array([3.0, 0]))

    def reached(a: np.ndarray, g: np.ndarray) -> np.ndarray:
        return np.linalg.norm(a - g, axis=-1) <= 0.5

    idx = torch.tensor([0, 1, 2])
    kept = her.HindsightSampler(her.parse("final"), buf, slice(2, 4), _reward, seed=0).relabel(idx, 3)
    assert kept.terminated.tolist() == [0.0, 0.0, 1.0]  # as stored
    # `final` gives every row the goal (3, 0): only the last row reaches it (under the original goal too)
    redo = her.HindsightSampler(her.parse("final"), buf, slice(2, 4), _reward, reached, seed=0)
    assert redo.relabel(idx, 3).terminated.tolist() == [0.0, 0.0, 1.0]
    # `future` with u -> 0 gives each row its own outcome: every one reaches its new goal
    b = her.HindsightSampler(her.parse("future"), buf, slice(2, 4), _reward, reached, seed=0)
    ep, st = buf.bookkeeping()
    assert her.goal_rows("future", np.arange(3), ep, st, buf.ptr, buf.size, 10, np.zeros(3)).tolist() == [
        0,
        1,
        2,
    ]
    out = b.relabel(idx, 3)
    own = out.obs[:, 2:] == torch.tensor([[1.0, 0], [2, 0], [3, 0]])
    rows_own = own.all(dim=1)
    assert torch.equal(out.terminated[rows_own], torch.ones(int(rows_own.sum())))


def test_sampler_state_round_trip_draws_the_same_relabeled_batches() -> None:
    def make() -> tuple[ReplayBuffer, her.HindsightSampler]:
        buf = ReplayBuffer(4, 1, 30, seed=5, goal_dim=2)
        _fill_goals(buf)
        return buf, her.HindsightSampler(her.parse("future"), buf, slice(2, 4), _reward, seed=7)

    buf_a, a = make()
    a.sample(16)
    state = {"buffer": buf_a.state_dict(), "her": a.state_dict()}
    buf_b, b = make()
    b.sample(3)  # b's RNGs move elsewhere, then are restored
    buf_b.load_state_dict(state["buffer"])
    b.load_state_dict(state["her"])
    for _ in range(3):
        x, y = a.sample(32), b.sample(32)
        assert torch.equal(x.obs, y.obs) and torch.equal(x.reward, y.reward)
    with pytest.raises(ValueError, match="HER state"):
        her.HindsightSampler(her.parse("final"), buf_b, slice(2, 4), _reward).load_state_dict(state["her"])


def _fill_goals(buf: ReplayBuffer) -> None:
    for t in range(40):
        g = np.array([t % 10, 0.0], np.float32)
        buf.add(np.array([t, 0, 9, 9]), np.zeros(1), -1.0, np.array([t, 0, 9, 9]), False, t % 10 == 9, g, g)


def test_end_episode_starts_a_new_episode_once() -> None:
    buf = ReplayBuffer(3, 1, 10)
    buf.end_episode()
    assert buf.episode == 0  # nothing written yet: no empty episode
    buf.add(np.zeros(3), np.zeros(1), 0.0, np.zeros(3), False, False)
    buf.end_episode()
    buf.end_episode()
    buf.add(np.zeros(3), np.zeros(1), 0.0, np.zeros(3), False, False)
    assert buf.bookkeeping()[0][:2].tolist() == [0, 1] and buf.bookkeeping()[1][:2].tolist() == [0, 0]


# --- real envs ----------------------------------------------------------------------------------------


def _collect(task_id: str, steps: int, her_spec: str = "future", seed: int = 0) -> loop.RunState:
    """A fresh HER run state after `steps` random env steps through the real loop's storage path."""
    task = registry.get_task(task_id)
    st = loop.new_state(task, "td3", seed, Budget(steps, steps, 1, 1), her_spec)
    env = make_env(task, seed)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset()
    for _ in range(steps):
        next_obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, env.action_space.shape))
        st.buffer.add(
            obs,
            np.zeros(env.action_space.shape),
            r,
            next_obs,
            term,
            trunc,
            info["achieved_goal"],
            info["desired_goal"],
        )
        obs = next_obs
        if term or trunc:
            obs, _ = env.reset()
    return st


def test_fetch_relabeled_rewards_equal_the_envs_compute_reward() -> None:
    st = _collect(FETCH, 130)  # two 50-step episodes and 30 steps of a third, still open
    env = make_env(registry.get_task(FETCH), 0)
    sampler, buf = st.her, st.buffer
    assert sampler is not None and sampler.compute_terminated is None  # Fetch never terminates
    idx = buf.sample_indices(256)
    b = sampler.relabel(idx, 204)
    achieved, desired = buf.goals(idx)
    goal = b.obs[:, env.goal_slice]
    expected = env.goal_reward(achieved.numpy(), goal.numpy(), None)
    np.testing.assert_array_equal(b.reward.numpy(), expected)
    assert torch.equal(b.next_obs[:, env.goal_slice], goal)
    assert torch.equal(goal[204:], desired[204:])  # unrelabeled rows keep their goal
    # the substitute goals are achieved goals of the same episode, not earlier than the row's step
    ep, step = buf.episode_index(idx[:204].numpy())
    all_ep, all_step = buf.episode_index(np.arange(buf.size))
    all_achieved, _ = buf.goals(torch.arange(buf.size))
    for i in range(204):
        same = np.flatnonzero((all_ep == ep[i]) & (all_step >= step[i]))
        assert any(torch.equal(goal[i], all_achieved[j]) for j in same)
    assert (b.reward[:204] == 0).float().mean() > (b.reward[204:] == 0).float().mean()  # HER finds success
    assert torch.all(b.terminated == 0)


def test_maze_compute_terminated_is_row_by_row_and_matches_success() -> None:
    env = make_env(registry.get_task("robotics/PointMaze_UMaze-v1"), 0)
    a = np.array([[0.0, 0.0], [1.0, 1.0], [0.2, 0.1]])
    g = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    assert env.goal_terminated(a, g).tolist() == [True, False, True]
    assert env.goal_reward(a, g, None).tolist() == [1.0, 0.0, 1.0]
    st = _collect("robotics/PointMaze_UMaze-v1", 40)
    assert st.her is not None and st.her.compute_terminated is not None


def test_her_needs_a_goal_conditioned_task() -> None:
    with pytest.raises(UsageError, match="classic/Pendulum-v1 is not"):
        loop.new_state(registry.get_task("classic/Pendulum-v1"), "td3", 0, Budget(10, 10, 1, 1), "future")
    base = registry.get_task("classic/Pendulum-v1")
    with pytest.raises(ValueError, match="needs the 'goal-conditioned' tag"):
        TaskSpec(**{**base._fields(), "her": "future"})
    # A bad HER default is the plugin's error, raised when its suite loads (the spec itself parses nothing).
    bad = TaskSpec(**{**base._fields(), "her": "fut", "tags": {GOAL_CONDITIONED}})
    suite = dataclasses.replace(registry.get_suite("classic"), name="bad-her", tasks=(bad,))
    with pytest.raises(UsageError, match="unknown HER strategy"):
        registry._check_suite("bad-her", suite)


@pytest.mark.slow
def test_a_her_run_resumes_exactly(tmp_path: object) -> None:
    task = registry.get_task(FETCH)
    budget = Budget(300, 100, 1, 1, learning_starts=100)
    whole = [
        r for r in loop.run_one(task, SMALL_TD3, 0, budget, her="future") if isinstance(r, loop.EvalRecord)
    ]
    assert len(whole) == 3
    # stop at 200, checkpoint, restore into a fresh state, continue: the same updates follow the same samples
    st = loop.new_state(task, SMALL_TD3, 0, budget, "future")
    gen = loop.run_one(task, SMALL_TD3, 0, budget, state=st)
    for r in gen:
        if isinstance(r, loop.EvalRecord) and r.step == 200:
            break
    saved = st.state_dict()
    assert "her" in saved
    fresh = loop.new_state(task, SMALL_TD3, 0, budget, "future")
    fresh.load_state_dict(saved)
    x, y = st.sample(64), fresh.sample(64)
    assert torch.equal(x.obs, y.obs) and torch.equal(x.reward, y.reward)
    with pytest.raises(ValueError, match="disagree on hindsight"):
        loop.new_state(task, SMALL_TD3, 0, budget).load_state_dict(saved)


# --- run keys, labels, plans ------------------------------------------------------------------------


def test_run_keys_without_her_are_unchanged_and_her_makes_its_own_row() -> None:
    sparse, classic = registry.get_suite("sparse"), registry.get_suite("classic")
    fetch, pendulum = sparse.task("FetchReach"), classic.task("Pendulum")
    agent = agentspec.parse("td3+expectile")
    b = sparse.budget("smoke", fetch)
    # keys computed before HER existed (main at 14e8418): a run without HER keeps its stored key
    assert plan.grid("sparse", [fetch], [agent], [0], lambda t: b)[0].key == "5f963ba4060ee2bc"
    assert (
        plan.grid("sparse", [fetch], [agent], [0], lambda t: b, lambda t: None)[0].key == "5f963ba4060ee2bc"
    )
    pb = classic.budget("smoke", pendulum)
    assert (
        plan.grid("classic", [pendulum], [agentspec.parse("td3")], [3], lambda t: pb)[0].key
        == "bf45e7343b2c2e15"
    )
    on = plan.grid("sparse", [fetch], [agent], [0], lambda t: b, lambda t: "future")[0]
    assert on.key != "5f963ba4060ee2bc" and on.her == "future" and on.config["her"] == "future"
    assert on.label == "robotics/FetchReach-v1 td3+expectile/her seed 0"
    other = plan.grid("sparse", [fetch], [agent], [0], lambda t: b, lambda t: "final")[0]
    assert other.key not in (on.key, "5f963ba4060ee2bc")


def test_plan_her_per_task() -> None:
    sparse = registry.get_suite("sparse")
    tasks = list(sparse.tasks)
    defaults = her.for_tasks(tasks, None, tasks_named=False)
    assert (
        defaults["robotics/FetchReach-v1"] == "future" and defaults["robotics/PointMaze_UMaze-v1"] == "future"
    )
    assert defaults["robotics/AdroitHandDoor-v1"] is None
    assert set(her.for_tasks(tasks, "none", tasks_named=False).values()) == {None}
    final = her.for_tasks(tasks, "final:k=2", tasks_named=False)
    assert final["robotics/HandReach-v1"] == "final:k=2" and final["robotics/AdroitHandPen-v1"] is None
    with pytest.raises(UsageError, match="task robotics/AdroitHandDoor-v1 is not goal-conditioned"):
        her.for_tasks([sparse.task("FetchReach"), sparse.task("AdroitHandDoor")], "future", tasks_named=True)
    with pytest.raises(UsageError, match="none of the selected tasks is goal-conditioned"):
        her.for_tasks(list(registry.get_suite("classic").tasks), "future", tasks_named=False)
    assert dataclasses.replace(sparse.task("FetchReach")).her == "future:k=4"


@pytest.mark.slow
def test_cli_her_errors_are_one_line_exit_2(tmp_path: object) -> None:
    env = {**os.environ, "MUJOCO_GL": "egl"}
    store = str(tmp_path) + "/r.db"  # type: ignore[operator]
    for args, text in (
        (
            ["--tasks", "AdroitHandDoor", "--her", "future"],
            "task robotics/AdroitHandDoor-v1 is not goal-conditioned",
        ),
        (["--tasks", "FetchReach", "--her", "futur"], "unknown HER strategy 'futur'"),
    ):
        res = cli("run", "--suite", "sparse", "--store", store, "--no-probe", *args, env=env)
        assert res.returncode == 2, res.stderr
        assert text in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr


@pytest.mark.slow
def test_results_and_status_tell_her_runs_apart(tmp_path: object) -> None:
    from viac_bench.results.store import Store

    path = str(tmp_path) + "/r.db"  # type: ignore[operator]
    with Store(path) as store:
        for key, config in (("a", {}), ("b", {"her": "future"})):
            store.upsert_run(
                key=key,
                suite="sparse",
                task_id=FETCH,
                task_version=1,
                agent="td3",
                config=config,
                seed=0,
                budget={"steps": 10},
            )
            store.add_evaluation(
                key, step=10, updates=0, wall_s=1.0, returns=[-1.0], lengths=[50], successes=[True]
            )
        assert [(e["run_key"], e["her"]) for e in store.evaluations()] == [("a", None), ("b", "future")]
    status = cli("status", "--store", path).stdout
    assert " td3/her " in status and " td3 " in status


@pytest.mark.slow
def test_the_fetchreach_learning_script_runs_its_arguments_and_exits_with_its_verdict() -> None:
    """benchmarks/her_fetchreach.py is the learning check (>= 90% success within 10k env steps) the tests do
    not run; here, on a budget far too short to learn, its arguments reach the runs, every evaluation is
    printed, and its exit status is the verdict it prints."""
    script = REPO / "benchmarks" / "her_fetchreach.py"
    args = ["--seeds", "0,1", "--steps", "100", "--eval-every", "50", "--eval-episodes", "1"]
    args += ["--learning-starts", "50", "--agent", "td3:hidden=16x16"]
    proc = subprocess.run(
        [sys.executable, str(script), *args],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
        env={**os.environ, "MUJOCO_GL": "egl"},
    )
    assert proc.returncode in (0, 1), proc.stdout + proc.stderr
    lines = proc.stdout.splitlines()
    header = "agent td3:hidden=16x16 her future:k=4 budget Budget(steps=100, eval_every=50, eval_episodes=1"
    assert header in lines[0] and "learning_starts=50" in lines[0], lines[0]
    for seed in (0, 1):
        evals = [ln.split()[:8] for ln in lines if ln.startswith(f"seed {seed} step ")]
        assert [(e[3], e[7]) for e in evals] == [("50", "0"), ("100", "50")], proc.stdout
        assert any(ln.startswith(f"seed {seed}: >= 90% success ") for ln in lines), proc.stdout
    verdict = "reached" if proc.returncode == 0 else "NOT reached"
    assert lines[-1] == f"RESULT: {verdict} >= 90% success within 100 env steps", proc.stdout
