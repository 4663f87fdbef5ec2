"""The single-run loop: one task, one agent spec, one seed, one budget -> a stream of records.

    for record in run_one(task, "td3+expectile", seed=0, budget=Budget(20_000, 1_000, 10, 1)):
        ...  # EvalRecord every `eval_every` env steps and at the end; TrainRecord every `train_every`

Protocol (DESIGN.md sections 1 and 3):
- uniform random actions for the first `learning_starts` env steps (the budget's, else the agent's), then the
  agent's exploring action; every transition is stored with `terminated` and `truncated` apart, so a
  time-limit truncation still bootstraps;
- from step `learning_starts` on, gradient updates at the agent's replay ratio: after env step t the run has
  done floor((t + 1 - learning_starts) * replay_ratio) updates in all (exact for fractional ratios). An agent
  that `defers_updates` (TD7's policy checkpoints) gets them later, all owed ones at once, at the end of a
  training episode where its `end_episode(return)` says so; the loop calls `end_episode` after every
  training episode that began at or after `learning_starts` (whose every action was the agent's);
- the agent's own buffer where it makes one (`make_replay_buffer`: TD7's prioritized one), else a uniform one;
- an evaluation runs K episodes of the deterministic policy on its own env (made with a seed apart from
  training's), episode k of every evaluation reset with the same seed, so evaluations differ only by the
  agent. Per episode: return, length and success (at any step, where the task has success); an agent that
  evaluates another policy than the one it trains says which (`evaluation_policy()`, kept in the record). The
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
from dataclasses import dataclass, field
from dataclasses import replace as dataclasses_replace
from typing import Any, SupportsFloat

import numpy as np

from viac_bench import allocator
from viac_bench import her as her_
from viac_bench.api import Agent, Budget, TaskSpec
from viac_bench.buffer import Batch, ReplayBuffer, stack_batches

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
    policy: dict[str, Any] | None = None
    """Which policy ran, from agents that evaluate another one than they train (`evaluation_policy()`;
    TD7: its checkpoint, e.g. `{"policy": "checkpoint", "updates": 38000, ...}`); None: the current one."""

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
class _TrainWindow:
    """What the next TrainRecord summarizes: the update metrics and the training episodes finished since the
    previous one (one window per run; `record` hands them over and starts the next window)."""

    sums: dict[str, float] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    finished: list[float] = field(default_factory=list)

    def add(self, metrics: dict[str, float]) -> None:
        for name, value in metrics.items():
            self.sums[name] = self.sums.get(name, 0.0) + value
            self.counts[name] = self.counts.get(name, 0) + 1

    def record(
        self, step: int, updates: int, episodes: int, steps_per_s: float, wall_s: float
    ) -> TrainRecord:
        rec = TrainRecord(
            step=step,
            updates=updates,
            episodes=episodes,
            metrics={name: self.sums[name] / self.counts[name] for name in self.sums},
            recent_return=float(np.mean(self.finished)) if self.finished else None,
            steps_per_s=steps_per_s,
            wall_s=wall_s,
        )
        self.sums, self.counts, self.finished = {}, {}, []
        return rec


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


def new_state(
    task: TaskSpec,
    agent_spec: str,
    seed: int,
    budget: Budget,
    her: str | None = None,
    device: str | None = None,
) -> RunState:
    """A fresh run: the agent built from its spec with `seed` on `device` (a resolved torch device; None:
    the CPU), an empty buffer sized for the budget, and with `her` (a HER spec, goal-conditioned tasks only)
    a sampler that relabels. The buffer stays in host memory; batches move to the agent's device."""
    from viac_bench import agentspec

    her_spec = her_.check_task(task, her)
    env = task.make(seed)
    agent = agentspec.parse(agent_spec).build(*_dims(env), seed, device)
    buffer, sampler = _replay(task, env, seed, agent, budget, her_spec)
    return RunState(agent, buffer, np.random.default_rng(seed), her=sampler)


def _dims(env: Any) -> tuple[int, int]:
    return int(env.observation_space.shape[0]), int(env.action_space.shape[0])


def _replay(
    task: TaskSpec, env: Any, seed: int, agent: Agent, budget: Budget, her_spec: Any
) -> tuple[ReplayBuffer, her_.HindsightSampler | None]:
    """One seed's empty buffer (sized for the budget) and, with HER, its sampler; `env` (never stepped)
    computes the relabeled rewards, or is closed."""
    obs_dim, act_dim = _dims(env)
    capacity = min(agent.config.buffer_size, budget.steps)
    goal_dim = int(env.goal_dim) if her_spec is not None else 0
    make = getattr(
        agent, "make_replay_buffer", None
    )  # an agent's own buffer (TD7: prioritized), else uniform
    if make is None:
        buffer = ReplayBuffer(obs_dim, act_dim, capacity, seed=seed, goal_dim=goal_dim)
    else:
        buffer = make(obs_dim, act_dim, capacity, seed, goal_dim)
    if her_spec is None:
        env.close()
        return buffer, None
    return buffer, her_.sampler_for(task, her_spec, buffer, env, seed)


def _store(
    buffer: ReplayBuffer,
    obs: Any,
    action: Any,
    reward: SupportsFloat,
    next_obs: Any,
    terminated: bool,
    truncated: bool,
    info: dict[str, Any],
) -> None:
    """Add one transition; with goal columns, the goal achieved by next_obs (the one the env's reward was
    computed from) and the desired goal too."""
    if buffer.goal_dim > 0:
        goals = (info["achieved_goal"], info["desired_goal"])
        buffer.add(obs, action, reward, next_obs, terminated, truncated, *goals)
    else:
        buffer.add(obs, action, reward, next_obs, terminated, truncated)


def run_one(
    task: TaskSpec,
    agent_spec: str,
    seed: int,
    budget: Budget,
    *,
    train_every: int = 1_000,
    state: RunState | None = None,
    her: str | None = None,
    device: str | None = None,
) -> Iterator[Record]:
    """Train `agent_spec` on `task` for `budget.steps` env steps, yielding records (see the module docstring).

    `state` continues a run (from `new_state` and `RunState.load_state_dict`); otherwise a fresh one starts,
    with hindsight relabeling `her` (a spec such as `future:k=4`; None: off), on `device` (a resolved torch
    device, `viac_bench.devices.resolve`; None: the CPU).
    """
    allocator.tune()  # large activations stay on the heap: viac_bench/allocator.py
    st = state if state is not None else new_state(task, agent_spec, seed, budget, her, device)
    agent, buffer, cfg = st.agent, st.buffer, st.agent.config
    learning_starts = cfg.learning_starts if budget.learning_starts is None else budget.learning_starts
    env = task.make(seed)
    eval_env = task.make(eval_reset_seed(seed, 0))
    t_start = time.perf_counter()
    t_last, step_last = t_start, st.step
    window = _TrainWindow()

    obs, _ = env.reset(seed=None if st.step == 0 else seed + st.step)
    if st.step:
        buffer.end_episode()  # resumed: the env restarts, so the buffer's episode ends here too
    # Summed as the env gives its rewards (a numpy scalar keeps its own precision).
    ep_return: Any = 0.0
    ep_start = st.step
    end_episode = getattr(agent, "end_episode", None)
    defers = bool(getattr(agent, "defers_updates", False))
    while st.step < budget.steps:
        t = st.step
        if t < learning_starts:
            action = st.rng.uniform(-1.0, 1.0, env.action_space.shape).astype(np.float32)
        else:
            action = agent.act(obs, explore=True)
        next_obs, reward, terminated, truncated, info = env.step(action)
        _store(buffer, obs, action, reward, next_obs, terminated, truncated, info)
        ep_return += reward
        obs = next_obs
        train_now = not defers
        if terminated or truncated:
            if end_episode is not None and ep_start >= learning_starts:  # every action was the agent's
                train_now = bool(end_episode(ep_return)) or train_now
            obs, _ = env.reset()
            st.episodes += 1
            window.finished.append(ep_return)
            ep_return, ep_start = 0.0, t + 1
        st.step += 1

        if t >= learning_starts and train_now:
            due = math.floor((t + 1 - learning_starts) * cfg.replay_ratio + 1e-9)
            while st.updates < due:
                window.add(agent.update(st.sample(cfg.batch_size)))
                st.updates += 1

        if st.step % train_every == 0 or st.step == budget.steps:
            now = time.perf_counter()
            rate = (st.step - step_last) / max(now - t_last, 1e-9)
            yield window.record(st.step, st.updates, st.episodes, rate, now - t_start)
            t_last, step_last = now, st.step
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
    policy = getattr(agent, "evaluation_policy", None)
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
        policy=None if policy is None else policy(),
    )


def discounted_returns(rewards: np.ndarray, gamma: float) -> np.ndarray:
    """G_t = r_t + gamma * G_{t+1}, with G = 0 after the last reward."""
    out = np.empty_like(rewards)
    g = 0.0
    for i in range(len(rewards) - 1, -1, -1):
        g = rewards[i] + gamma * g
        out[i] = g
    return out


# --- seeds batched in one process -------------------------------------------------------------------


@dataclass
class SeedsState:
    """The state of S runs that train in lockstep in one process (`run_seeds`): one agent with a seed axis,
    and per seed its buffer, random-action RNG and episode counter. `of(k)` is seed k's `RunState`-like view
    for records; `state_dict()` is one checkpoint for the group."""

    agent: Agent
    seeds: list[int]
    buffers: list[ReplayBuffer]
    rngs: list[np.random.Generator]
    samplers: list[her_.HindsightSampler | None]
    step: int = 0
    updates: int = 0
    episodes: list[int] | None = None

    def __post_init__(self) -> None:
        if self.episodes is None:
            self.episodes = [0] * len(self.seeds)

    def sample(self, batch_size: int) -> Batch:
        """One batch [S, B, ...]: seed k's from its own buffer (through its HER sampler, if any)."""
        pairs = zip(self.buffers, self.samplers, strict=True)
        return stack_batches([b.sample(batch_size) if h is None else h.sample(batch_size) for b, h in pairs])

    def state_dict(self) -> dict[str, Any]:
        return {
            "agent": self.agent.state_dict(),
            "seeds": list(self.seeds),
            "buffers": [b.state_dict() for b in self.buffers],
            "rngs": [r.bit_generator.state for r in self.rngs],
            "step": self.step,
            "updates": self.updates,
            "episodes": list(self.episodes or []),
            "her": [None if h is None else h.state_dict() for h in self.samplers],
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if list(state["seeds"]) != self.seeds:
            raise ValueError(f"checkpoint is for seeds {state['seeds']}, these runs are seeds {self.seeds}")
        self.agent.load_state_dict(state["agent"])
        for b, s in zip(self.buffers, state["buffers"], strict=True):
            b.load_state_dict(s)
        for r, s in zip(self.rngs, state["rngs"], strict=True):
            r.bit_generator.state = s
        self.step, self.updates = int(state["step"]), int(state["updates"])
        self.episodes = [int(e) for e in state["episodes"]]
        for h, s in zip(self.samplers, state["her"], strict=True):
            if (h is None) != (s is None):
                raise ValueError("the checkpoint and these runs disagree on hindsight relabeling (HER)")
            if h is not None:
                h.load_state_dict(s)


def new_seeds_state(
    task: TaskSpec,
    agent_spec: str,
    seeds: list[int],
    budget: Budget,
    her: str | None = None,
    device: str | None = None,
) -> SeedsState:
    """Fresh S runs: one agent built with the seed list on `device`, and per seed the buffer, RNG and HER
    sampler that `new_state` makes for that seed."""
    from viac_bench import agentspec

    her_spec = her_.check_task(task, her)
    envs = [task.make(s) for s in seeds]
    agent = agentspec.parse(agent_spec).build(*_dims(envs[0]), list(seeds), device)
    replays = [_replay(task, env, s, agent, budget, her_spec) for env, s in zip(envs, seeds, strict=True)]
    return SeedsState(
        agent,
        list(seeds),
        [b for b, _ in replays],
        [np.random.default_rng(s) for s in seeds],
        [h for _, h in replays],
    )


def run_seeds(
    task: TaskSpec,
    agent_spec: str,
    seeds: list[int],
    budget: Budget,
    *,
    train_every: int = 1_000,
    state: SeedsState | None = None,
    her: str | None = None,
    device: str | None = None,
) -> Iterator[tuple[int, Record]]:
    """`run_one` for several seeds at once, yielding (seed, record) pairs: S envs step in lockstep, one
    agent holds the S seeds' networks on a leading axis (batched matmuls, one optimizer step for all), and
    each seed keeps its own envs, buffer and random streams, so seed s's records are those of
    `run_one(task, agent_spec, s, budget)` up to float reassociation in the batched matmuls. The agent's
    algorithm must declare `supports_seed_axis` (the built-in td3 and sac do)."""
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"run_seeds needs distinct seeds, got {seeds}")
    allocator.tune()
    st = state if state is not None else new_seeds_state(task, agent_spec, list(seeds), budget, her, device)
    agent, cfg, n = st.agent, st.agent.config, len(seeds)
    if getattr(agent, "defers_updates", False):  # its seeds' episodes end apart: no shared update step
        raise ValueError(f"{agent_spec}: an agent that defers updates to its episode ends cannot batch seeds")
    assert st.episodes is not None
    learning_starts = cfg.learning_starts if budget.learning_starts is None else budget.learning_starts
    envs = [task.make(s) for s in seeds]
    eval_envs = [task.make(eval_reset_seed(s, 0)) for s in seeds]
    t_start = time.perf_counter()
    t_last, step_last = t_start, st.step
    windows = [_TrainWindow() for _ in seeds]

    obs = np.stack(
        [e.reset(seed=None if st.step == 0 else s + st.step)[0] for e, s in zip(envs, seeds, strict=True)]
    )
    if st.step:
        for b in st.buffers:
            b.end_episode()  # resumed: the envs restart, so the buffers' episodes end here too
    ep_return = np.zeros(n)
    while st.step < budget.steps:
        t = st.step
        if t < learning_starts:
            shape = envs[0].action_space.shape
            actions = np.stack([r.uniform(-1.0, 1.0, shape).astype(np.float32) for r in st.rngs])
        else:
            actions = agent.act(obs, explore=True)  # [S, act_dim]
        for k, env in enumerate(envs):
            next_obs, reward, terminated, truncated, info = env.step(actions[k])
            _store(st.buffers[k], obs[k], actions[k], reward, next_obs, terminated, truncated, info)
            ep_return[k] += reward
            if terminated or truncated:
                next_obs, _ = env.reset()
                st.episodes[k] += 1
                windows[k].finished.append(float(ep_return[k]))
                ep_return[k] = 0.0
            obs[k] = next_obs
        st.step += 1

        if t >= learning_starts:
            due = math.floor((t + 1 - learning_starts) * cfg.replay_ratio + 1e-9)
            while st.updates < due:
                metrics: dict[str, Any] = agent.update(st.sample(cfg.batch_size))  # name -> one per seed
                for k, window in enumerate(windows):
                    window.add({name: values[k] for name, values in metrics.items()})
                st.updates += 1

        if st.step % train_every == 0 or st.step == budget.steps:
            now = time.perf_counter()
            rate = (st.step - step_last) / max(now - t_last, 1e-9)
            for k, seed in enumerate(seeds):
                yield seed, windows[k].record(st.step, st.updates, st.episodes[k], rate, now - t_start)
            t_last, step_last = now, st.step
        if st.step % budget.eval_every == 0 or st.step == budget.steps:
            records = evaluate_seeds(task, agent, eval_envs, seeds, budget.eval_episodes, st)
            wall = time.perf_counter() - t_start
            for s, rec in zip(seeds, records, strict=True):
                yield s, dataclasses_replace(rec, wall_s=wall)
    for e in envs + eval_envs:
        e.close()


def evaluate_seeds(
    task: TaskSpec, agent: Agent, envs: list[Any], seeds: list[int], episodes: int, st: SeedsState
) -> list[EvalRecord]:
    """`evaluate` for an agent with a seed axis: episode k of every seed runs in lockstep (seed s's env
    reset with `eval_reset_seed(s, k)`, as its unbatched run does); a seed whose episode ended waits."""
    gamma = agent.config.gamma
    n = len(seeds)
    out: list[dict[str, list[Any]]] = [
        {"returns": [], "lengths": [], "successes": [], "biases": []} for _ in seeds
    ]
    for ep in range(episodes):
        obs = np.stack(
            [env.reset(seed=eval_reset_seed(s, ep))[0] for env, s in zip(envs, seeds, strict=True)]
        )
        states: list[list[np.ndarray]] = [[] for _ in seeds]
        acts: list[list[np.ndarray]] = [[] for _ in seeds]
        rewards: list[list[float]] = [[] for _ in seeds]
        success = [False] * n
        running = [True] * n
        while any(running):
            actions = agent.act(obs, explore=False)
            for k, env in enumerate(envs):
                if not running[k]:
                    continue
                states[k].append(obs[k].copy())
                acts[k].append(actions[k])
                o, reward, terminated, truncated, info = env.step(actions[k])
                rewards[k].append(float(reward))
                success[k] = success[k] or bool(info.get("success", False))
                obs[k] = o
                running[k] = not (terminated or truncated)
        longest = max(len(x) for x in states)
        pad_s = np.zeros((n, longest, obs.shape[-1]), dtype=np.float32)
        pad_a = np.zeros((n, longest, actions.shape[-1]), dtype=np.float32)
        for k in range(n):
            pad_s[k, : len(states[k])] = np.stack(states[k])
            pad_a[k, : len(acts[k])] = np.stack(acts[k])
        q = agent.q_value(pad_s, pad_a).astype(np.float64)  # [S, longest]
        for k in range(n):
            r = np.asarray(rewards[k], dtype=np.float64)
            out[k]["biases"].append(q[k, : len(r)] - discounted_returns(r, gamma))
            out[k]["returns"].append(float(np.sum(r)))
            out[k]["lengths"].append(len(r))
            out[k]["successes"].append(success[k])
    return [
        EvalRecord(
            step=st.step,
            updates=st.updates,
            returns=o["returns"],
            lengths=o["lengths"],
            successes=o["successes"] if task.has_success else None,
            q_bias=float(np.mean(np.concatenate(o["biases"]))),
            wall_s=0.0,
        )
        for o in out
    ]
