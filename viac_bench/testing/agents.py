"""`check_agent`: an agent keeps the contract of `viac_bench.contracts.Agent`, its operator hook included."""

from __future__ import annotations

import io
import json
from typing import Any

import numpy as np

from viac_bench.contracts import Agent
from viac_bench.core import agentspec, registry
from viac_bench.envs.multiagent import Team
from viac_bench.testing._shared import Expect, conformance, expecter
from viac_bench.testing.helpers import random_batch, team_kwargs, team_of

REQUIRED_METRICS = ("critic_loss", "target_mean", "bootstrap_mean")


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

    parsed = agentspec.parse(spec)
    team, obs_dim, act_dim = team_of(parsed, team, obs_dim, act_dim)
    with conformance(f"agent {parsed.canonical}", "the agent contract") as problems:
        check = _AgentCheck(parsed, obs_dim, act_dim, seed, batch_size, updates, team, problems)
        agent, spy = check.build()
        obs = check.acting(agent)
        batches = check.random_batches()
        check.updates_of(agent, spy, batches[:updates])
        check.q_values(agent)
        check.target()
        check.optional_members()
        check.restore(agent, batches[updates:], obs)
        if parsed.supports_seed_axis:
            check.seed_axis()


class _AgentCheck:
    """The steps of `check_agent`, on one parsed spec at the sizes, seed and team it is checked with.

    One random generator (`rng`, seeded with `seed`) draws the observations and actions of the steps in
    the order `check_agent` calls them; each step builds its own agent where it needs a fresh one."""

    def __init__(
        self,
        parsed: Any,
        obs_dim: int,
        act_dim: int,
        seed: int,
        batch_size: int,
        updates: int,
        team: Team | None,
        problems: list[str],
    ) -> None:
        self.parsed, self.obs_dim, self.act_dim, self.seed = parsed, obs_dim, act_dim, seed
        self.batch_size, self.updates, self.team = batch_size, updates, team
        self.problems = problems
        self.expect: Expect = expecter(problems)
        self.rng = np.random.default_rng(seed)

    def fresh(self, seed: int | list[int] | None = None) -> Any:
        """A new agent of the spec, as `viac-bench run` builds it (default: with the check's seed)."""
        seed = self.seed if seed is None else seed
        return self.parsed.build(self.obs_dim, self.act_dim, seed, team=self.team)

    def build(self) -> tuple[Any, _SpyOperator]:
        """The agent, built on a spy of its operator: an `Agent`, calling `operator.setup(agent)` once, its
        config holding the values the env loop reads from it."""

        parsed, expect = self.parsed, self.expect
        algo, op = registry.agents.get(parsed.algorithm), registry.operators.get(parsed.operator)
        spy = _SpyOperator(op.build(parsed.operator_config))
        agent = algo.build(
            self.obs_dim, self.act_dim, parsed.config, spy, self.seed, **team_kwargs(self.team)
        )
        expect(
            isinstance(agent, Agent), f"{type(agent).__name__} does not implement viac_bench.contracts.Agent"
        )
        expect(
            spy.calls["setup"] == 1 and spy.model is agent,
            f"building the agent must call operator.setup(agent) once; it was called {spy.calls['setup']} "
            "time(s)" + ("" if spy.model is None or spy.model is agent else " with another object"),
        )
        for attr in ("gamma", "batch_size", "buffer_size", "learning_starts", "replay_ratio"):
            # the env loop reads these from agent.config: they must be the spec's (and the run key's)
            if not hasattr(agent.config, attr):
                self.problems.append(f"agent.config has no {attr!r}")
            elif getattr(agent.config, attr) != getattr(parsed.config, attr, None):
                self.problems.append(
                    f"agent.config.{attr} is {getattr(agent.config, attr)!r}, not the built config's "
                    f"{getattr(parsed.config, attr, None)!r}"
                )
        return agent, spy

    def acting(self, agent: Any) -> np.ndarray:
        """`act` gives float32 [act_dim] actions in [-1, 1], deterministic acting is repeatable and the same
        seed builds an agent that acts the same. Returns the observation it acted on."""
        expect, act_dim = self.expect, self.act_dim
        obs = self.rng.standard_normal(self.obs_dim).astype(np.float32)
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
            np.array_equal(agent.act(obs, False), agent.act(obs, False)),
            "deterministic act is not repeatable",
        )
        expect(
            np.array_equal(agent.act(obs, False), self.fresh().act(obs, False)),
            "the same seed built a different agent",
        )
        return obs

    def random_batches(self) -> list[Any]:
        """2 * `updates` random batches: those of the first updates, then those after a restore."""
        # lazy: torch, which the driver and the commands that never train do not import
        import torch

        gen = torch.Generator().manual_seed(self.seed)
        return [
            random_batch(self.obs_dim, self.act_dim, self.batch_size, gen, self.team)
            for _ in range(2 * self.updates)
        ]

    def updates_of(self, agent: Any, spy: _SpyOperator, batches: list[Any]) -> None:
        """Every update reports the required metrics as finite floats, one of them `actor_loss`, and goes
        through the operator's hooks once, which gave the shapes they must."""
        expect, updates = self.expect, self.updates
        seen: set[str] = set()
        for i, b in enumerate(batches):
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
                f"{updates} updates called operator.{hook} {spy.calls[hook]} time(s); the critic target must "
                "go through the operator hook once per update",
            )
        self.problems.extend(spy.problems.values())

    def q_values(self, agent: Any) -> None:
        """`q_value` of N observations and actions gives finite [N]."""
        q = agent.q_value(
            self.rng.standard_normal((7, self.obs_dim)).astype(np.float32),
            self.rng.uniform(-1, 1, (7, self.act_dim)).astype(np.float32),
        )
        ok = isinstance(q, np.ndarray) and q.shape == (7,)
        self.expect(ok, f"q_value must give [N], got {getattr(q, 'shape', q)}")
        if ok:
            self.expect(bool(np.all(np.isfinite(q))), "q_value gave non-finite values")

    def target(self) -> None:
        """`terminated` stops bootstrapping and `truncated` does not (the target is `td_target`'s)."""
        # lazy: torch, which the driver and the commands that never train do not import
        import torch

        size, expect = self.batch_size, self.expect
        agent = self.fresh()
        gen = torch.Generator().manual_seed(self.seed + 7)
        b = random_batch(self.obs_dim, self.act_dim, size, gen, self.team, 0.0)
        ones, zeros = torch.ones(size), torch.zeros(size)
        reward = b.reward.mean().item()
        m = agent.update(type(b)(b.obs, b.action, b.reward, b.next_obs, terminated=ones, truncated=zeros))
        got = m.get("target_mean", float("nan"))
        expect(
            abs(got - reward) <= 1e-5 * max(1.0, abs(reward)),
            f"with every transition terminated, target_mean must be the mean reward {reward:.6g}, got "
            f"{got:.6g}: `terminated` must stop bootstrapping "
            "(td_target(reward, terminated, gamma, next_value))",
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

    def optional_members(self) -> None:
        """The agent's optional members (viac_bench.contracts.Agent), where it has them: its own buffer is a
        `ReplayBuffer` it trains from; an agent that defers updates has `end_episode` returning a bool; and
        `evaluation_policy()` is a JSON object (the store keeps it)."""

        # lazy: replay (torch) only for the checks that train
        from viac_bench.learning.buffer import ReplayBuffer

        expect, obs_dim, act_dim, size = self.expect, self.obs_dim, self.act_dim, self.batch_size
        agent = self.fresh()
        make = getattr(agent, "make_replay_buffer", None)
        if make is not None:
            buf = make(obs_dim, act_dim, 4 * size, self.seed, 0)
            expect(
                isinstance(buf, ReplayBuffer),
                f"make_replay_buffer gave {type(buf).__name__}, not a ReplayBuffer",
            )
            if isinstance(buf, ReplayBuffer):
                rng = np.random.default_rng(self.seed)
                for _ in range(4 * size):
                    o, o2 = rng.standard_normal((2, obs_dim)).astype(np.float32)
                    a = rng.uniform(-1, 1, act_dim).astype(np.float32)
                    buf.add(o, a, float(rng.standard_normal()), o2, False, False)
                for i in range(self.updates):  # the batches of its own buffer, as the loop samples them
                    m = agent.update(buf.sample(size))
                    bad = {k: v for k, v in m.items() if not (isinstance(v, float) and np.isfinite(v))}
                    expect(
                        not bad,
                        f"update {i} on its own buffer's batches: metrics must be finite floats: {bad}",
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

    def restore(self, agent: Any, batches: list[Any], obs: np.ndarray) -> None:
        """The state_dict round trip is exact: `agent`, saved through `torch.save` and restored with
        `torch.load(weights_only=True)` into a differently seeded instance, and the restored one make the
        same updates on `batches`, then act on `obs` and value the same."""

        # lazy: torch, which the driver and the commands that never train do not import
        import torch

        expect, updates = self.expect, self.updates
        buf = io.BytesIO()
        torch.save(agent.state_dict(), buf)
        buf.seek(0)
        restored = self.fresh(self.seed + 1)
        restored.load_state_dict(torch.load(buf, weights_only=True))
        for i, b in enumerate(batches):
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
                f"after load_state_dict and {updates} updates, act(explore={explore}) differs; "
                f"{_RESTORE_HINT}",
            )
        qo = self.rng.standard_normal((7, self.obs_dim)).astype(np.float32)
        qa = self.rng.uniform(-1, 1, (7, self.act_dim)).astype(np.float32)
        expect(
            np.array_equal(agent.q_value(qo, qa), restored.q_value(qo, qa)),
            f"after load_state_dict q_value differs; {_RESTORE_HINT}",
        )

    def seed_axis(self) -> None:
        """An agent built with two seeds at once updates, acts and values as the two agents built with each
        seed alone (float tolerance); the first difference found is reported, as one problem."""
        # lazy: torch, which the driver and the commands that never train do not import
        import torch

        # lazy: replay (torch) only for the checks that train
        from viac_bench.learning.buffer import stack_batches

        obs_dim, act_dim, batch_size, team = self.obs_dim, self.act_dim, self.batch_size, self.team
        seeds = [self.seed, self.seed + 1]
        batched = self.fresh(seeds)
        singles = [self.fresh(s) for s in seeds]
        gen = torch.Generator().manual_seed(self.seed + 7)
        for i in range(self.updates):
            per_seed = [random_batch(obs_dim, act_dim, batch_size, gen, team) for _ in seeds]
            m = batched.update(stack_batches(per_seed))
            for k, (agent, b) in enumerate(zip(singles, per_seed, strict=True)):
                mk = agent.update(b)
                if set(mk) != set(m):
                    self.problems.append(
                        f"seed axis: update {i} metrics {sorted(m)} vs one seed's {sorted(mk)}"
                    )
                    return
                bad = [n for n, v in mk.items() if not np.isclose(m[n][k], v, rtol=1e-4, atol=1e-5)]
                if bad:
                    self.problems.append(
                        f"seed axis: update {i}, seed {seeds[k]}: {bad} differ from the agent built with "
                        f"that seed alone ({[(m[n][k], mk[n]) for n in bad]})"
                    )
                    return
        rng = np.random.default_rng(self.seed)
        obs = rng.standard_normal((len(seeds), 3, obs_dim)).astype(np.float32)
        act = rng.uniform(-1, 1, (len(seeds), 3, act_dim)).astype(np.float32)
        acts, qs = batched.act(obs, explore=False), batched.q_value(obs, act)
        for k, agent in enumerate(singles):
            if not np.allclose(acts[k], agent.act(obs[k], explore=False), atol=1e-5):
                self.problems.append(
                    f"seed axis: seed {seeds[k]}'s deterministic actions differ from its own agent's"
                )
            if not np.allclose(qs[k], agent.q_value(obs[k], act[k]), rtol=1e-4, atol=1e-4):
                self.problems.append(f"seed axis: seed {seeds[k]}'s q_value differs from its own agent's")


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
