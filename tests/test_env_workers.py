"""The envs of a job as one vector env (`viac_bench.run.loop.make_envs`), stepped in this process or in worker
processes (`viac-bench run --env-workers N`): the records are the same bit for bit, through the runner's own
worker processes too."""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from conftest import cli
from run_helpers import PENDULUM, drive_into_store, specs

from viac_bench.contracts import Budget
from viac_bench.core import registry
from viac_bench.envs import make_env
from viac_bench.run.events import Record
from viac_bench.run.loop import new_state, run_one, run_seeds
from viac_bench.run.plan import RunOptions
from viac_bench.run.vector_envs import make_envs

HOPPER = registry.get_task("mujoco/Hopper-v1")
#: Hopper's episodes end (terminated) at different steps for each seed, in training and in evaluation.
SHORT = Budget(steps=300, eval_every=150, eval_episodes=2, seeds=1, learning_starts=150)
#: Where the envs step does not depend on the networks' width: small ones.
TD3 = "td3:hidden=32x32"


def _bare(record: Record) -> dict[str, Any]:
    """A record without its wall-clock fields."""
    fields = dataclasses.asdict(record)
    fields.pop("wall_s")
    fields.pop("steps_per_s", None)
    return {"type": type(record).__name__, **fields}


@pytest.mark.slow
def test_seeds_whose_episodes_end_apart_give_the_same_records_with_env_workers() -> None:
    def records(env_workers: int) -> list[tuple[int, dict[str, Any]]]:
        out = run_seeds(HOPPER, TD3, [0, 1, 2], SHORT, train_every=50, env_workers=env_workers)
        return [(s, _bare(r)) for s, r in out]

    in_process = records(0)
    episodes = {r["episodes"] for _, r in in_process if r["type"] == "TrainRecord" and r["step"] == 300}
    assert len(episodes) > 1  # the seeds' episodes did end apart
    for workers in (1, 3):  # 1: the three envs step one at a time; 3: all at once
        assert records(workers) == in_process, workers


@pytest.mark.heavy
@pytest.mark.slow
def test_a_her_run_gives_the_same_records_with_an_env_worker() -> None:
    fetch = registry.get_task("robotics/FetchReach-v1")  # truncated at 50 steps: HER reads the final info
    budget = Budget(steps=120, eval_every=120, eval_episodes=1, seeds=1, learning_starts=60)
    runs = [list(run_one(fetch, TD3, 0, budget, train_every=60, her="future", env_workers=w)) for w in (0, 1)]
    assert [_bare(r) for r in runs[1]] == [_bare(r) for r in runs[0]]


def test_the_buffer_holds_the_transitions_of_the_plain_env_across_its_episode_ends() -> None:
    """The stored next observation at a time limit is the episode's last, not the next one's first, and the
    transition after it starts from the unseeded reset (what stepping one gymnasium env by hand gives)."""
    budget = Budget(steps=450, eval_every=450, eval_episodes=1, seeds=1, learning_starts=450)  # all random
    state = new_state(PENDULUM, "td3", 7, budget)
    list(run_one(PENDULUM, "td3", 7, budget, state=state))
    rows = state.buffer.batch(torch.arange(450))
    env, rng = make_env(PENDULUM, 7), np.random.default_rng(7)
    obs, _ = env.reset()
    for t in range(450):
        action = rng.uniform(-1.0, 1.0, (1,)).astype(np.float32)
        next_obs, reward, terminated, truncated, _ = env.step(action)
        assert np.array_equal(rows.obs[t].numpy(), obs) and np.array_equal(rows.next_obs[t].numpy(), next_obs)
        assert (rows.reward[t].item(), rows.truncated[t].item()) == (np.float32(reward), float(truncated)), t
        obs = env.reset()[0] if terminated or truncated else next_obs
    assert rows.truncated.sum().item() == 2  # Pendulum's time limit: steps 200 and 400


@pytest.mark.slow
def test_the_runner_steps_env_workers_in_its_worker_processes(tmp_path: Path) -> None:
    plan = specs([PENDULUM], agents=(TD3,), seeds=(0, 1), budget=Budget(300, 300, 1, 1, learning_starts=150))
    got = []
    for env_workers in (0, 2):
        options = RunOptions(
            tmp_path / f"ckpt{env_workers}", torch_threads=1, vectorize_seeds=2, env_workers=env_workers
        )
        summary, _, evals, ok = drive_into_store(tmp_path / str(env_workers), plan, 1, options=options)
        assert ok and sorted(summary.completed) == sorted(s.key for s in plan), summary
        got.append([(e["run_key"], e["step"], e["returns"], e["q_bias"]) for e in evals])
    assert got[1] == got[0]


def _make_env_workers(queue: Any) -> None:
    try:
        make_envs(PENDULUM, [0, 1], env_workers=2)
        queue.put("started")
    except ValueError as exc:
        queue.put(str(exc))


@pytest.mark.slow
def test_a_daemonic_process_is_told_in_one_line_to_step_in_process() -> None:
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_make_env_workers, args=(queue,), daemon=True)
    proc.start()
    message = queue.get(timeout=120)
    proc.join()
    assert message == "env_workers needs worker processes, which a daemonic process cannot start: use 0"


@pytest.mark.slow
def test_a_negative_env_workers_flag_is_refused_in_one_line(tmp_path: Path) -> None:
    proc = cli("run", "--suite", "classic", "--env-workers", "-1", "--store", str(tmp_path / "r.db"))
    assert proc.returncode == 2 and "--env-workers must be >= 0, got -1" in proc.stderr
    assert not (tmp_path / "r.db").exists()
