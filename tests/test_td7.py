"""TD7: its pieces against hand-worked values, its target, loss and priorities against directly written
formulas, its policy checkpoints, and its runs through the env loop, the store and a bitwise resume.
(The agent contract with every operator: test_agents.py, parametrized over the registry.)"""

from __future__ import annotations

import dataclasses
import io
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import cli
from viac_bench_agents.config import TD7_NOT_USED, TD7Config
from viac_bench_agents.td7 import (
    ACCEPTED,
    ASSESSING,
    REJECTED,
    CheckpointRule,
    Encoder,
    ValueClip,
    avg_l1_norm,
    lap_huber,
    lap_priority,
    sale_loss,
)

from viac_bench.contracts import Budget, UsageError
from viac_bench.core import agentspec, registry
from viac_bench.learning.hyperparameters import OffPolicyConfig
from viac_bench.learning.prioritized import PrioritizedReplayBuffer
from viac_bench.results.store import Store
from viac_bench.run.events import EvalRecord
from viac_bench.run.loop import new_state, run_one
from viac_bench.run.plan import run_key
from viac_bench.testing import random_batch

OBS, ACT, B = 4, 2, 16
SMALL = "td7:zs_dim=16,encoder_hidden=16,critic_hidden=16,actor_hidden=16"
PENDULUM = registry.get_task("classic/Pendulum-v1")
STORED = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "td7_learning.db"


def _agent(spec: str = SMALL, seed: int = 0):
    return agentspec.parse(spec).build(OBS, ACT, seed)


def _batch(seed: int = 1):
    return random_batch(OBS, ACT, B, torch.Generator().manual_seed(seed))


def _fill(agent, n: int = 64) -> PrioritizedReplayBuffer:
    buf = agent.make_replay_buffer(OBS, ACT, n, 0, 0)
    rng = np.random.default_rng(0)
    for _ in range(n):
        o, o2 = rng.standard_normal(OBS).astype(np.float32), rng.standard_normal(OBS).astype(np.float32)
        buf.add(o, rng.uniform(-1, 1, ACT).astype(np.float32), float(rng.standard_normal()), o2, False, False)
    return buf


# --- the pieces, by hand ---------------------------------------------------------------------------


def test_avg_l1_norm_divides_by_the_mean_absolute_value():
    x = torch.tensor([[1.0, -2.0, 3.0, -6.0], [0.0, 0.0, 0.0, 0.0]])
    out = avg_l1_norm(x).tolist()
    assert out[0] == pytest.approx([1 / 3, -2 / 3, 1.0, -2.0]) and out[1] == [0.0] * 4  # eps: no 0 / 0


def test_lap_huber_is_quadratic_below_the_threshold_and_linear_above():
    td = torch.tensor([[0.5, -2.0], [1.0, 0.0]])  # [critics, B]
    # critic 1: 0.5 * 0.5^2 and 1 * 2 -> mean 1.0625; critic 2: |1| is not below 1 -> 1 * 1, and 0 -> 0.5
    assert lap_huber(td, 1.0).item() == pytest.approx(1.0625 + 0.5)
    # threshold 2: 0.125 and 2 * 2 -> 2.0625; 0.5 * 1 and 0 -> 0.25
    assert lap_huber(td, 2.0).item() == pytest.approx(2.0625 + 0.25)
    d = td.clone().requires_grad_()
    lap_huber(d, 1.0).backward()
    assert (d.grad * 2).tolist() == [[0.5, -1.0], [1.0, 0.0]]  # per row: delta below 1, sign(delta) above


def test_lap_priority_is_the_larger_critic_error_floored_and_raised_to_alpha():
    td = torch.tensor([[0.5, -3.0, 0.2], [-2.0, 1.5, 0.1]])
    assert lap_priority(td, 1.0, 0.4).tolist() == pytest.approx([2**0.4, 3**0.4, 1.0])
    assert lap_priority(td, 0.1, 1.0).tolist() == pytest.approx([2.0, 3.0, 0.2])


def test_value_clip_is_zero_until_published_then_the_range_of_targets_seen():
    clip = ValueClip()
    v = torch.tensor([-3.0, 0.0, 7.0])
    assert clip(v).tolist() == [0.0, 0.0, 0.0]  # TD7's initial range [0, 0]
    clip.observe(torch.tensor([-1.0, 3.0]))
    clip.observe(torch.tensor([2.0, 5.0]))
    assert clip(v).tolist() == [0.0, 0.0, 0.0]  # observed, not yet published
    clip.publish()
    assert (clip.low, clip.high) == (-1.0, 5.0) and clip(v).tolist() == [-1.0, 0.0, 5.0]


def test_checkpoint_rule_accepts_rejects_and_tightens_as_td7_does():
    rule = CheckpointRule()
    assert rule.judge(10.0) == ACCEPTED and rule.best_min_return == 10.0  # anything beats -inf
    assert rule.judge(5.0) == REJECTED and rule.best_min_return == 10.0
    assert rule.judge(12.0) == ACCEPTED and rule.best_min_return == 12.0
    rule.tighten(0.9, 3)  # after checkpoint_warmup updates
    assert rule.best_min_return == pytest.approx(10.8) and rule.episodes_needed == 3
    assert [rule.judge(r) for r in (11.0, 20.0, 11.5)] == [ASSESSING, ASSESSING, ACCEPTED]
    assert rule.best_min_return == 11.0  # the smallest return of the assessment
    assert rule.judge(10.0) == REJECTED  # ends the assessment at once, after one episode
    assert [rule.judge(r) for r in (15.0, 9.0)] == [ASSESSING, REJECTED]
    assert rule.episodes == 0 and rule.min_return == math.inf


def _hand_encoder() -> Encoder:
    """obs, action and zs of width 1, hidden width 1, every weight 1 and bias 0: zs = sign(elu(elu(s)))
    and zsa = elu(elu(zs + a))."""
    enc = Encoder(1, 1, 1, 1, torch.Generator().manual_seed(0))
    with torch.no_grad():
        for p in enc.parameters():
            p.fill_(0.0)
        for layer in (enc.zs1, enc.zs2, enc.zs3, enc.zsa1, enc.zsa2, enc.zsa3):
            layer.weight.fill_(1.0)
    return enc


def test_sale_loss_by_hand():
    enc = _hand_encoder()
    obs, next_obs = torch.tensor([[2.0], [2.0]]), torch.tensor([[3.0], [3.0]])
    action = torch.tensor([[0.5], [-3.0]])

    def elu(x: float) -> float:
        return x if x > 0 else math.exp(x) - 1

    # zs = zs' = 1 (AvgL1Norm of one positive number); zsa = elu(elu(1 + a))
    want = ((elu(elu(1.5)) - 1) ** 2 + (elu(elu(-2.0)) - 1) ** 2) / 2
    assert sale_loss(enc, obs, action, next_obs).item() == pytest.approx(want)


def test_sale_loss_has_no_gradient_through_the_next_states_embedding():
    enc = Encoder(3, 2, 4, 8, torch.Generator().manual_seed(0))
    b = random_batch(3, 2, 8, torch.Generator().manual_seed(1))
    params = list(enc.parameters())

    def grads(loss: torch.Tensor) -> list[torch.Tensor]:
        return list(torch.autograd.grad(loss, params))

    pred = enc.zsa(enc.zs(b.obs), b.action)
    constant = torch.nn.functional.mse_loss(pred, enc.zs(b.next_obs).detach())
    through = torch.nn.functional.mse_loss(enc.zsa(enc.zs(b.obs), b.action), enc.zs(b.next_obs))
    ours = grads(sale_loss(enc, b.obs, b.action, b.next_obs))
    assert all(torch.equal(g, h) for g, h in zip(ours, grads(constant), strict=True))
    assert not all(torch.equal(g, h) for g, h in zip(ours, grads(through), strict=True))


# --- the agent's target, loss and priorities, against formulas written out --------------------------


def _direct_target(agent, batch):
    """TD7.train's target, written out: the target actor on the fixed target encoder plus clipped noise, the
    min of the target critics, clipped, then r + gamma (1 - terminated) V."""
    cfg, enc = agent.config, agent.fixed_encoder_target
    with torch.no_grad():
        zs = enc.zs(batch.next_obs)
        noise = (torch.randn((B, ACT), generator=agent.gen) * cfg.target_noise).clamp(
            -cfg.noise_clip, cfg.noise_clip
        )
        a = (agent.actor_target(batch.next_obs, zs) + noise).clamp(-1, 1)
        q = agent.critic_target(batch.next_obs, a, enc.zsa(zs, a), zs).min(dim=0).values
        v = q.clamp(agent.value_clip.low, agent.value_clip.high)
        target = batch.reward + cfg.gamma * (1 - batch.terminated) * v
        fz = agent.fixed_encoder.zs(batch.obs)
        qs = agent.critic(batch.obs, batch.action, agent.fixed_encoder.zsa(fz, batch.action), fz)
    return v, target, target.unsqueeze(0) - qs


def _trained(spec: str):
    agent = _agent(spec)
    for i in range(5):  # past two target updates: clip range, targets and fixed encoders not at init
        agent.update(_batch(100 + i))
    return agent


@pytest.mark.parametrize("op", ["none", "expectile"])
def test_target_loss_and_priorities_are_td7s(op):
    """The update's target is TD7's; its loss is LAP's Huber (none) or the expectile loss (expectile, the
    VIAC paper's VI-TD7); the priorities are LAP's from the same TD errors under both operators."""
    agent = _trained(f"{SMALL},target_update_every=2+{op}")
    assert (agent.value_clip.low, agent.value_clip.high) != (0.0, 0.0)
    buf = _fill(agent)
    batch = buf.sample(B)
    state = agent.gen.get_state()
    v, target, td = _direct_target(agent, batch)
    agent.gen.set_state(state)
    m = agent.update(batch)
    assert m["bootstrap_mean"] == pytest.approx(v.mean().item(), abs=1e-6)
    assert m["target_mean"] == pytest.approx(target.mean().item(), abs=1e-6)
    per_critic = [torch.where(d > 0, 0.75, 0.25).mul(d.square()).mean() for d in td]
    want = lap_huber(td, 1.0) if op == "none" else (per_critic[0] + per_critic[1]) / 2
    assert m["critic_loss"] == pytest.approx(want.item(), rel=1e-5)
    expected = lap_priority(td, 1.0, 0.4)
    for row in batch.index.unique():  # a row drawn twice keeps one of its two (target noise differs)
        assert torch.isclose(buf.priority[row], expected[batch.index == row]).any()


@pytest.mark.parametrize("op", ["none", "bon:n=4", "pg"])
def test_the_next_states_target_embedding_is_computed_once_per_update(op):
    """TD7 embeds s' with the fixed target encoder once; the operator's actions and values both read it (pg's
    improvement steps embed the batch's states s, which are other states)."""
    agent = _agent(f"{SMALL}+{op}")
    calls = []
    zs = agent.fixed_encoder_target.zs
    agent.fixed_encoder_target.zs = lambda obs: calls.append(obs.data_ptr()) or zs(obs)
    batch = _batch()
    agent.update(batch)
    assert calls.count(batch.next_obs.data_ptr()) == 1
    assert len(calls) == (2 if op == "pg" else 1)  # pg's k=1 step embeds s
    assert agent._next_zs is None


def test_uniform_replay_when_prioritized_is_false():
    agent = _agent(f"{SMALL},prioritized=false")
    buf = agent.make_replay_buffer(OBS, ACT, 8, 0, 0)
    assert type(buf).__name__ == "ReplayBuffer"


def test_hard_target_updates_every_n_updates_in_td7s_order():
    agent = _agent(f"{SMALL},target_update_every=3")
    buf = _fill(agent)
    snap = {k: [p.clone() for p in getattr(agent, k).parameters()] for k in ("encoder", "fixed_encoder")}
    for _ in range(2):
        agent.update(buf.sample(B))
    assert all(
        torch.equal(p, q)
        for p, q in zip(agent.fixed_encoder.parameters(), snap["fixed_encoder"], strict=True)
    )
    buf.max_priority = 100.0
    enc_before = [p.clone() for p in agent.encoder.parameters()]  # the encoder the third update starts from
    agent.update(buf.sample(B))
    pairs = [("actor_target", "actor"), ("critic_target", "critic"), ("fixed_encoder", "encoder")]
    for target, online in pairs:
        assert all(
            torch.equal(p, q)
            for p, q in zip(
                getattr(agent, target).parameters(), getattr(agent, online).parameters(), strict=True
            )
        )
    old_fixed = snap["fixed_encoder"]  # fixed target encoder <- the fixed encoder before the update
    assert all(
        torch.equal(p, q) for p, q in zip(agent.fixed_encoder_target.parameters(), old_fixed, strict=True)
    )
    assert not all(torch.equal(p, q) for p, q in zip(agent.encoder.parameters(), enc_before, strict=True))
    assert buf.max_priority == pytest.approx(float(buf.priority[: buf.size].max()))  # reset at the update
    assert (agent.value_clip.low, agent.value_clip.high) == (
        agent.value_clip.seen_low,
        agent.value_clip.seen_high,
    )


# --- policy checkpoints -----------------------------------------------------------------------------


def test_checkpoint_is_taken_at_an_accepted_episode_and_is_what_evaluation_runs():
    agent = _agent()
    buf = _fill(agent)
    for _ in range(4):
        agent.update(buf.sample(B))
    assert agent.defers_updates
    assert agent.end_episode(-50.0) is True  # the first assessment: accepted, then train
    assert agent.evaluation_policy() == {
        "policy": "checkpoint",
        "updates": 4,
        "episodes": 1,
        "min_return": -50.0,
    }
    obs = np.linspace(-1, 1, OBS, dtype=np.float32)
    o, a = np.stack([obs, -obs]), np.zeros((2, ACT), np.float32)
    greedy, q = agent.act(obs, explore=False), agent.q_value(o, a)
    current = agent.actor(torch.as_tensor(obs), agent.fixed_encoder.zs(torch.as_tensor(obs)))
    assert np.array_equal(greedy, current.detach().numpy())  # just copied
    for _ in range(6):
        agent.update(buf.sample(B))
    assert np.array_equal(agent.act(obs, explore=False), greedy)  # the checkpoint, not the moved actor
    assert np.array_equal(agent.q_value(o, a), q)  # and the critic saved with it
    assert agent.end_episode(-80.0) is True  # below the best: rejected, train, checkpoint kept
    assert agent.evaluation_policy()["updates"] == 4
    assert agent.end_episode(-20.0) is True
    assert agent.evaluation_policy() == {
        "policy": "checkpoint",
        "updates": 10,
        "episodes": 1,
        "min_return": -20.0,
    }
    assert not np.array_equal(agent.act(obs, explore=False), greedy)


def test_after_the_warmup_a_policy_is_assessed_on_more_episodes():
    agent = _agent(f"{SMALL},checkpoint_warmup=3,checkpoint_episodes=2")
    buf = _fill(agent)
    assert agent.end_episode(0.0) is True  # before the warmup: one episode decides
    for _ in range(4):  # the fourth update starts past the warmup
        agent.update(buf.sample(B))
    assert agent.checkpoint_rule.episodes_needed == 2
    assert agent.checkpoint_rule.best_min_return == 0.0  # 0 * 0.9
    assert agent.end_episode(1.0) is False  # still assessing: no training yet
    assert agent.end_episode(2.0) is True
    assert agent.evaluation_policy()["episodes"] == 2 and agent.evaluation_policy()["min_return"] == 1.0


@pytest.mark.parametrize("mode", ["schedule", "off"])
def test_other_checkpoint_modes_evaluate_the_current_policy(mode):
    agent = _agent(f"{SMALL},checkpoints={mode}")
    buf = _fill(agent)
    agent.end_episode(0.0)
    for _ in range(3):
        agent.update(buf.sample(B))
    obs = np.ones(OBS, np.float32)
    x = torch.as_tensor(obs)
    with torch.no_grad():
        assert np.array_equal(
            agent.act(obs, explore=False), agent.actor(x, agent.fixed_encoder.zs(x)).numpy()
        )
    assert agent.evaluation_policy() == {"policy": "current", "updates": 3}
    assert agent.defers_updates == (mode == "schedule")


def test_td7_config_extends_the_shared_one_declaring_each_shared_field_once():
    """TD7Config is the shared OffPolicyConfig without the three fields TD7 has no use for; of the shared
    fields it declares only `learning_starts` again (TD7's default), and the shared range checks name td7."""
    shared = {f.name for f in dataclasses.fields(OffPolicyConfig)}
    assert issubclass(TD7Config, OffPolicyConfig)
    not_used = shared - {f.name for f in dataclasses.fields(TD7Config)}
    assert not_used == set(TD7_NOT_USED) == {"lr", "hidden", "polyak"}
    assert shared & set(vars(TD7Config)["__annotations__"]) == {"learning_starts", *TD7_NOT_USED}
    assert (TD7Config().learning_starts, OffPolicyConfig().learning_starts) == (25_000, 10_000)
    with pytest.raises(UsageError, match="td7: replay_ratio=0.0 is out of range"):
        agentspec.parse("td7:replay_ratio=0")


@pytest.mark.parametrize(("name", "value"), [("lr", 1e-3), ("hidden", (64, 64)), ("polyak", 0.01)])
def test_a_shared_option_td7_does_not_use_is_refused_by_name(name: str, value: object):
    """Set in a spec or in code, `lr`, `hidden` or `polyak` is one line naming it and td7's options, never
    silently ignored."""
    valid = ", ".join(sorted(f.name for f in dataclasses.fields(TD7Config)))
    spelled = "x".join(map(str, value)) if isinstance(value, tuple) else str(value)
    with pytest.raises(UsageError) as parsed:
        agentspec.parse(f"td7:{name}={spelled}")
    assert str(parsed.value).startswith(f"unknown td7 option {name!r}; valid: {valid}")
    with pytest.raises(UsageError) as built:
        TD7Config(**{name: value})
    message = str(built.value)
    assert "\n" not in message and message.startswith(f"td7: {name} is not a td7 option (")
    assert message.endswith(f"; valid: {valid}") and TD7_NOT_USED[name] in message


def test_td7_runs_stored_in_the_repository_keep_their_keys(tmp_path):
    """Every td7 (and td3) run of benchmarks/results/td7_learning.db is keyed as today's code keys its
    spec: the config a run key hashes (`AgentSpec.identity`) is exactly the stored one, so a plan finds it."""
    for suffix in ("", "-wal", "-shm"):  # a copy: a reader beside the store would touch its -shm
        source = STORED.with_name(STORED.name + suffix)
        if source.exists():
            shutil.copyfile(source, tmp_path / (STORED.name + suffix))
    with Store(tmp_path / STORED.name, read_only=True) as store:
        runs = store.runs()
    assert {r.agent for r in runs} >= {"td7"}
    for r in runs:
        spec = agentspec.parse(r.agent)
        task = registry.get_suite(r.suite).task(r.task_id)
        assert spec.identity() == r.config, r.agent
        assert run_key(task, spec.canonical, spec.identity(), r.seed, Budget(seeds=1, **r.budget)) == r.key


def test_bad_settings_are_one_line_errors():
    with pytest.raises(UsageError, match="checkpoints='sometimes' is not one of on, schedule, off"):
        agentspec.parse("td7:checkpoints=sometimes")
    with pytest.raises(UsageError, match="td7: target_update_every=0 is out of range"):
        agentspec.parse("td7:target_update_every=0")
    with pytest.raises(UsageError, match="td7 takes one seed"):
        agentspec.parse(SMALL).build(OBS, ACT, [0, 1])


# --- through the env loop, the store and a resume ------------------------------------------------------


def _evals(spec: str, budget: Budget, **kw) -> list[EvalRecord]:
    return [r for r in run_one(PENDULUM, spec, 0, budget, train_every=100, **kw) if isinstance(r, EvalRecord)]


@pytest.mark.slow
def test_the_loop_trains_td7_at_the_ends_of_assessed_episodes():
    """Pendulum's episodes are 200 steps; learning starts at 150: the episode [0, 200) had random actions
    and is not assessed; [200, 400) is, and its end runs the 250 updates owed since step 150; [400, 600)
    runs 200 more. Between episode ends the update count stands still."""
    evals = _evals(f"{SMALL},batch_size=32", Budget(700, 100, 1, 1, learning_starts=150))
    assert [e.updates for e in evals] == [0, 0, 0, 250, 250, 450, 450]
    assert all(e.policy is not None and e.policy["policy"] == "checkpoint" for e in evals)
    assert evals[2].policy["updates"] == 0  # the initial networks until the first accepted assessment
    assert evals[3].policy["updates"] == 0 and evals[3].policy["episodes"] == 1  # accepted at step 400
    assert evals[-1].policy["updates"] in (0, 250)  # an accepted policy is the one trained to an episode end
    assert all(np.isfinite(e.q_bias) for e in evals)


def test_without_checkpoints_td7_updates_every_step_and_evaluates_the_current_policy():
    evals = _evals(f"{SMALL},batch_size=32,checkpoints=off", Budget(400, 200, 1, 1, learning_starts=150))
    assert [e.updates for e in evals] == [50, 250]
    assert evals[-1].policy == {"policy": "current", "updates": 250}


def test_td7s_buffer_is_prioritized_and_its_priorities_move():
    state = new_state(PENDULUM, f"{SMALL},batch_size=32", 0, Budget(450, 450, 1, 1, learning_starts=150))
    list(run_one(PENDULUM, "unused", 0, Budget(450, 450, 1, 1, learning_starts=150), state=state))
    buf = state.buffer
    assert isinstance(buf, PrioritizedReplayBuffer) and buf is state.agent.replay
    assert not torch.all(buf.priority[: buf.size] == 1.0)
    assert torch.all(buf.priority[: buf.size] >= 1.0)  # max(|delta|, 1)^0.4 >= 1, and new rows at the max


@pytest.mark.slow
def test_a_checkpoint_round_trip_resumes_bitwise():
    """RunState (agent, prioritized buffer with its priorities, checkpoint rule, value clip, RNGs) through
    torch.save and torch.load(weights_only=True): the resumed run's records equal the original's when both
    continue from the same state, to the last bit."""
    budget = Budget(750, 150, 1, 1, learning_starts=150)
    spec = f"{SMALL},batch_size=32,target_update_every=50+expectile"
    state = new_state(PENDULUM, spec, 0, budget)
    for rec in run_one(PENDULUM, spec, 0, budget, state=state):
        if isinstance(rec, EvalRecord) and rec.step == 450:
            break  # stopped mid-run, as a runner does after an evaluation, with updates owed
    assert state.agent.updates == 250 and state.step == 450
    saved = io.BytesIO()
    torch.save(state.state_dict(), saved)
    saved.seek(0)
    resumed = new_state(PENDULUM, spec, 0, budget)
    resumed.load_state_dict(torch.load(saved, weights_only=True))

    def rest(st):
        return [r for r in run_one(PENDULUM, spec, 0, budget, state=st) if isinstance(r, EvalRecord)]

    a, b = rest(state), rest(resumed)
    assert [(r.step, r.updates, r.returns, r.q_bias, r.policy) for r in a] == [
        (r.step, r.updates, r.returns, r.q_bias, r.policy) for r in b
    ]
    assert a[-1].updates > 250 and [r.step for r in a] == [600, 750]
    assert torch.equal(state.buffer.priority, resumed.buffer.priority)
    for (k, x), (_, y) in zip(
        state.agent.state_dict()["nets"].items(), resumed.agent.state_dict()["nets"].items(), strict=True
    ):
        assert all(torch.equal(x[n], y[n]) for n in x), k


@pytest.mark.slow
def test_the_store_keeps_which_policy_each_evaluation_ran(tmp_path):
    from run_helpers import drive_into_store, specs

    budget = Budget(steps=600, eval_every=300, eval_episodes=1, seeds=1, learning_starts=200)
    grid = specs([PENDULUM], agents=(f"{SMALL},batch_size=32", "td3:hidden=16x16"), budget=budget)
    summary, _, evals, ok = drive_into_store(tmp_path, grid, workers=1)
    assert summary.ok and ok == "ok"
    by_agent = {}
    for e in evals:
        by_agent.setdefault(e["agent"].split(":")[0], []).append(e["policy"])
    assert by_agent["td3"] == [None, None]
    assert [p["policy"] for p in by_agent["td7"]] == ["checkpoint", "checkpoint"]
    assert by_agent["td7"][0]["updates"] == 0  # the initial networks: nothing accepted by step 300
    assert by_agent["td7"][-1]["updates"] in (0, 200)  # [200, 400) accepted them, [400, 600) maybe its own


@pytest.mark.slow
def test_batching_seeds_is_refused_in_one_line_with_the_reason(tmp_path):
    store = str(tmp_path / "r.db")
    proc = cli("run", "--suite", "classic", "--agents", "td7", "--vectorize-seeds", "2", "--store", store)
    assert proc.returncode == 2
    line = proc.stderr.strip()
    assert "\n" not in line and "td7: each td7 seed trains at the ends of its own episodes" in line


def test_vi_td7_loss_is_the_mean_over_both_critics():
    """VI-TD7's critic loss is the VIAC code's: the mean over both critics of each one's mean expectile loss,
    0.5 (L1 + L2), where td3's and sac's expectile loss is L1 + L2 (their scripts add the two)."""
    td = torch.tensor([[2.0, -1.0], [0.5, -3.0]])  # [critics, batch]: target - prediction
    l1 = (0.75 * 2.0**2 + 0.25 * 1.0**2) / 2  # weight tau = 0.75 above the prediction, 0.25 below
    l2 = (0.75 * 0.5**2 + 0.25 * 3.0**2) / 2
    assert (l1, l2) == (1.625, 1.21875)
    assert _agent(f"{SMALL}+expectile").operator.critic_loss(td).item() == pytest.approx(0.5 * (l1 + l2))
    assert agentspec.parse("vi-td7").build(OBS, ACT, 0).operator.critic_loss(td).item() == pytest.approx(
        0.5 * (l1 + l2)
    )
    td3 = agentspec.parse("td3+expectile").build(OBS, ACT, 0)
    assert td3.operator.critic_loss(td.unsqueeze(1)).item() == pytest.approx(l1 + l2)  # [critics, seeds, B]


def test_vi_td7_is_td7_with_expectile():
    assert agentspec.canonical("vi-td7") == "td7+expectile"
    assert (
        agentspec.canonical("vi-td7:tau=0.9,learning_starts=5000")
        == "td7:learning_starts=5000+expectile:tau=0.9"
    )


@pytest.mark.slow
def test_the_cli_lists_td7_and_resolves_every_hyperparameter():
    import dataclasses
    import json

    from viac_bench_agents.td7 import TD7Config

    listed = cli("list", "agents", "--format", "json")
    assert listed.returncode == 0 and "td7" in {a["name"] for a in json.loads(listed.stdout)}
    proc = cli("agent", "td7+expectile", "--format", "json")
    assert proc.returncode == 0, proc.stderr
    resolved = json.loads(proc.stdout)
    assert resolved["spec"] == "td7+expectile" and resolved["operator_config"] == {"tau": 0.75}
    fields = {f.name: f.default for f in dataclasses.fields(TD7Config)}
    assert resolved["algorithm_config"] == fields
