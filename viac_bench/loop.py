"""The single-run loop: one task, one agent spec, one seed, one budget -> a stream of records.

    for record in run_one(task, "td3+expectile", seed=0, budget=Budget(20_000, 1_000, 10, 1)):
        ...  # EvalRecord every `eval_every` env steps and at the end; TrainRecord every `train_every`

Protocol (DESIGN.md sections 1 and 3):
- uniform random actions for the first `learning_starts` env steps (the budget's, else the agent's), then the
  agent's exploring action; every transition is stored with `terminated` and `truncated` apart, so a
  time-limit truncation still bootstraps;
- from step `learning_starts` on, gradient updates at the agent's replay ratio: after env step t the run has
  done floor((t + 1 - learning_starts) * replay_ratio) updates in all (exact for fractional ratios);
- an evaluation runs K episodes of the deterministic policy on its own env (made with a seed apart from
  training's), episode k of every evaluation reset with the same seed, so evaluations differ only by the
  agent. Per episode: return, length and success (at any step, where the task has success). The
  overestimation bias is the mean over all evaluation states of Q(s_t, a_t) minus the discounted
  Monte-Carlo return from s_t within the episode (the VIAC code's Q-bias; at a time-limit truncation the
  return is cut off, which biases it towards overestimation near the end of an episode alike for all agents).

Hindsight relabeling (`her="future:k=4"`, goal-conditioned tasks only): the buffer also stores each
transition's achieved and desired goals, and batches come from `viac_bench.her.HindsightSampler`, which
relabels a share of them at sampling time; agents receive an ordinary `Batch` either way.

The loop's state (`RunState`: agent, buffer, counters, the action RNG, the HER sampler) is an explicit
object, so a runner can snapshot it with `RunState.state_dict()` between records and continue from
`run_one(..., state=...)`. A resumed run restarts the training episode that was in progress (envs are not
snapshotted); the episode in the buffer is then cut short without a terminal flag, as by a time limit, and the
buffer starts a new episode (HER never takes a goal across the cut).
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from viac_bench import her as her_
from viac_bench.api import Agent, Budget, TaskSpec
from viac_bench.buffer import Batch, ReplayBuffer

#: Evaluation envs are seeded apart from training envs.
EVAL_SEED_OFFSET = 1_000_000


def eval_reset_seed(seed: int, episode: int) -> int:
    """The reset seed of evaluation episode `episode` of a run with seed `seed` (the same every time)."""
    return EVAL_SEED_OFFSET + 1000 * seed + episode


@dataclass(frozen=True)
class EvalRecord:
    """One evaluation of the deterministic policy."""

    step: int
    """Env steps of training done when the evaluation ran."""
    updates: int
    returns: list[float]
    lengths: list[int]
    successes: list[bool] | None
    """Success at any step of each episode; None when the task has no success signal."""
    q_bias: float
    """Mean over evaluation states of Q(s, a) - discounted Monte-Carlo return from s."""
    wall_s: float
    """Seconds since the run (this call of run_one) started."""

    @property
    def mean_return(self) -> float:
        return float(np.mean(self.returns))

    @property
    def success_rate(self) -> float | None:
        return None if self.successes is None else float(np.mean(self.successes))


@dataclass(frozen=True)
class TrainRecord:
    """Training progress: means of the update metrics since the previous TrainRecord."""

    step: int
    updates: int
    episodes: int
    metrics: dict[str, float]
    recent_return: float | None
    """Mean return of the training episodes finished since the previous TrainRecord (None if none)."""
    steps_per_s: float
    """Env steps per wall-clock second since the previous TrainRecord."""
    wall_s: float


Record = EvalRecord | TrainRecord


@dataclass
class RunState:
    """Everything of a run that changes as it goes (a runner checkpoints this)."""

    agent: Agent
    buffer: ReplayBuffer
    rng: np.random.Generator
    """Draws the random actions before learning starts."""
    step: int = 0
    updates: int = 0
    episodes: int = 0
    her: her_.HindsightSampler | None = None
    """Relabels sampled batches (None: HER off, batches come straight from the buffer)."""

    def sample(self, batch_size: int) -> Batch:
        return self.buffer.sample(batch_size) if self.her is None else self.her.sample(batch_size)

    def state_dict(self) -> dict[str, Any]:
        out = {
            "agent": self.agent.state_dict(),
            "buffer": self.buffer.state_dict(),
            "rng": self.rng.bit_generator.state,
            "step": self.step,
            "updates": self.updates,
            "episodes": self.episodes,
        }
        if self.her is not None:  # absent without HER: checkpoints of such runs are unchanged
            out["her"] = self.her.state_dict()
        return out

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if (self.her is None) != ("her" not in state):
            raise ValueError("the checkpoint and this run disagree on hindsight relabeling (HER)")
        self.agent.load_state_dict(state["agent"])
        self.buffer.load_state_dict(state["buffer"])
        self.rng.bit_generator.state = state["rng"]
        self.step, self.updates, self.episodes = (
            int(state["step"]),
            int(state["updates"]),
            int(state["episodes"]),
        )
        if self.her is not None:
            self.her.load_state_dict(state["her"])


def new_state(task: TaskSpec, agent_spec: str, seed: int, budget: Budget, her: str | None = None) -> RunState:
    """A fresh run: the agent built from its spec with `seed`, an empty buffer sized for the budget, and with
    `her` (a HER spec, goal-conditioned tasks only) a sampler that relabels."""
    from viac_bench import agentspec

    her_spec = her_.check_task(task, her)
    env = task.make(seed)
    obs_dim, act_dim = int(env.observation_space.shape[0]), int(env.action_space.shape[0])
    agent = agentspec.parse(agent_spec).build(obs_dim, act_dim, seed)
    capacity = min(agent.config.buffer_size, budget.steps)
    goal_dim = int(env.goal_dim) if her_spec is not None else 0
    buffer = ReplayBuffer(obs_dim, act_dim, capacity, seed=seed, goal_dim=goal_dim)
    sampler = None
    if her_spec is not None:  # this env, never stepped, computes the relabeled rewards
        sampler = her_.sampler_for(task, her_spec, buffer, env, seed)
    else:
        env.close()
    return RunState(agent, buffer, np.random.default_rng(seed), her=sampler)


def run_one(
    task: TaskSpec,
    agent_spec: str,
    seed: int,
    budget: Budget,
    *,
    train_every: int = 1_000,
    state: RunState | None = None,
    her: str | None = None,
) -> Iterator[Record]:
    """Train `agent_spec` on `task` for `budget.steps` env steps, yielding records (see the module docstring).

    `state` continues a run (from `new_state` and `RunState.load_state_dict`); otherwise a fresh one starts,
    with hindsight relabeling `her` (a spec such as `future:k=4`; None: off).
    """
    st = state if state is not None else new_state(task, agent_spec, seed, budget, her)
    agent, buffer, cfg = st.agent, st.buffer, st.agent.config
    learning_starts = cfg.learning_starts if budget.learning_starts is None else budget.learning_starts
    env = task.make(seed)
    eval_env = task.make(eval_reset_seed(seed, 0))
    t_start = time.perf_counter()
    t_last, step_last = t_start, st.step
    sums: dict[str, float] = {}
    counts: dict[str, int] = {}
    finished: list[float] = []

    obs, _ = env.reset(seed=None if st.step == 0 else seed + st.step)
    if st.step:
        buffer.end_episode()  # resumed: the env restarts, so the buffer's episode ends here too
    goals = buffer.goal_dim > 0
    ep_return = 0.0
    while st.step < budget.steps:
        t = st.step
        if t < learning_starts:
            action = st.rng.uniform(-1.0, 1.0, env.action_space.shape).astype(np.float32)
        else:
            action = agent.act(obs, explore=True)
        next_obs, reward, terminated, truncated, info = env.step(action)
        if goals:  # the goal achieved by next_obs: the one the env's reward was computed from
            buffer.add(
                obs,
                action,
                reward,
                next_obs,
                terminated,
                truncated,
                info["achieved_goal"],
                info["desired_goal"],
            )
        else:
            buffer.add(obs, action, reward, next_obs, terminated, truncated)
        ep_return += reward
        obs = next_obs
        if terminated or truncated:
            obs, _ = env.reset()
            st.episodes += 1
            finished.append(ep_return)
            ep_return = 0.0
        st.step += 1

        if t >= learning_starts:
            due = math.floor((t + 1 - learning_starts) * cfg.replay_ratio + 1e-9)
            while st.updates < due:
                for k, v in agent.update(st.sample(cfg.batch_size)).items():
                    sums[k] = sums.get(k, 0.0) + v
                    counts[k] = counts.get(k, 0) + 1
                st.updates += 1

        if st.step % train_every == 0 or st.step == budget.steps:
            now = time.perf_counter()
            yield TrainRecord(
                step=st.step,
                updates=st.updates,
                episodes=st.episodes,
                metrics={k: sums[k] / counts[k] for k in sums},
                recent_return=float(np.mean(finished)) if finished else None,
                steps_per_s=(st.step - step_last) / max(now - t_last, 1e-9),
                wall_s=now - t_start,
            )
            t_last, step_last = now, st.step
            sums, counts, finished = {}, {}, []
        if st.step % budget.eval_every == 0 or st.step == budget.steps:
            yield evaluate(
                task, agent, eval_env, seed, budget.eval_episodes, st, time.perf_counter() - t_start
            )
    env.close()
    eval_env.close()


def evaluate(
    task: TaskSpec, agent: Agent, env: Any, seed: int, episodes: int, st: RunState, wall_s: float
) -> EvalRecord:
    """K deterministic episodes on `env`; returns, lengths, success and the overestimation bias."""
    gamma = agent.config.gamma
    returns, lengths, successes, biases = [], [], [], []
    for k in range(episodes):
        obs, _ = env.reset(seed=eval_reset_seed(seed, k))
        states, actions, rewards = [], [], []
        success = False  # success at any step (not at reset: a goal met before acting is no success)
        done = False
        while not done:
            action = agent.act(obs, explore=False)
            states.append(obs)
            actions.append(action)
            obs, reward, terminated, truncated, info = env.step(action)
            rewards.append(reward)
            success = success or bool(info.get("success", False))
            done = terminated or truncated
        mc = discounted_returns(np.asarray(rewards, dtype=np.float64), gamma)
        q = agent.q_value(np.stack(states), np.stack(actions)).astype(np.float64)
        biases.append(q - mc)
        returns.append(float(np.sum(rewards)))
        lengths.append(len(rewards))
        successes.append(success)
    return EvalRecord(
        step=st.step,
        updates=st.updates,
        returns=returns,
        lengths=lengths,
        successes=successes if task.has_success else None,
        q_bias=float(np.mean(np.concatenate(biases))),
        wall_s=wall_s,
    )


def discounted_returns(rewards: np.ndarray, gamma: float) -> np.ndarray:
    """G_t = r_t + gamma * G_{t+1}, with G = 0 after the last reward."""
    out = np.empty_like(rewards)
    g = 0.0
    for i in range(len(rewards) - 1, -1, -1):
        g = rewards[i] + gamma * g
        out[i] = g
    return out
