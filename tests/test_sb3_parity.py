"""Our TD3 update against Stable-Baselines3's on identical weights and batches (needs the `bench` extra).

With the target noise set to 0 (the only random draw in an update), both must make the same updates: same
critic loss, same critics, actor and targets after an actor (delayed) step. This pins our TD3 to a reference
implementation line for line: target, twin-critic MSE, policy delay, Polyak order, Adam.
"""

import numpy as np
import pytest
import torch

from viac_bench.envs import make_env

sb3 = pytest.importorskip("stable_baselines3")

from stable_baselines3.common.logger import configure  # noqa: E402
from stable_baselines3.common.type_aliases import ReplayBufferSamples  # noqa: E402

from viac_bench.core import agentspec, registry  # noqa: E402
from viac_bench.testing import random_batch  # noqa: E402


def _linears(seq: torch.nn.Module) -> list[torch.nn.Linear]:
    return [m for m in seq.modules() if isinstance(m, torch.nn.Linear)]


def _load(ours_mlp, member: int, linears: list[torch.nn.Linear]) -> None:
    with torch.no_grad():
        for i, lin in enumerate(linears):
            ours_mlp.weights[i][member].copy_(lin.weight.T)
            ours_mlp.biases[i][member, 0].copy_(lin.bias)


def _close(ours_mlp, member: int, linears: list[torch.nn.Linear]) -> bool:
    return all(
        torch.allclose(ours_mlp.weights[i][member], lin.weight.T, atol=1e-5)
        and torch.allclose(ours_mlp.biases[i][member, 0], lin.bias, atol=1e-5)
        for i, lin in enumerate(linears)
    )


def test_td3_update_matches_sb3():
    task = registry.get_task("classic/Pendulum-v1")
    env = make_env(task, 0)
    model = sb3.TD3(
        "MlpPolicy", env, learning_rate=3e-4, batch_size=32, tau=0.005, gamma=0.99, policy_delay=2,
        target_policy_noise=0.0, target_noise_clip=0.5, policy_kwargs=dict(net_arch=[64, 64]), seed=0,
        device="cpu",
    )  # fmt: skip
    model.set_logger(configure(None, []))
    ours = agentspec.parse("td3:hidden=64x64,batch_size=32,target_noise=0").build(3, 1, 1)
    pairs = [
        (ours.actor, 0, _linears(model.actor.mu)),
        (ours.actor_target, 0, _linears(model.actor_target.mu)),
        (ours.critic.net, 0, _linears(model.critic.qf0)),
        (ours.critic.net, 1, _linears(model.critic.qf1)),
        (ours.critic_target.net, 0, _linears(model.critic_target.qf0)),
        (ours.critic_target.net, 1, _linears(model.critic_target.qf1)),
    ]
    for mlp, member, lins in pairs:
        _load(mlp, member, lins)

    gen = torch.Generator().manual_seed(0)
    for step in range(6):
        b = random_batch(3, 1, 32, gen)
        samples = ReplayBufferSamples(b.obs, b.action, b.next_obs, b.terminated[:, None], b.reward[:, None])
        model.replay_buffer.sample = lambda *a, s=samples, **k: s  # type: ignore[method-assign]
        model.train(gradient_steps=1, batch_size=32)
        metrics = ours.update(b)
        sb3_loss = model.logger.name_to_value["train/critic_loss"]  # mean over this call's one update
        assert metrics["critic_loss"] == pytest.approx(sb3_loss, rel=1e-4, abs=1e-6), step
        for mlp, member, lins in pairs:
            assert _close(mlp, member, lins), f"parameters differ after update {step + 1}"
    obs = np.random.default_rng(0).standard_normal((5, 3)).astype(np.float32)
    theirs, _ = model.predict(obs, deterministic=True)
    assert np.allclose(ours.act(obs[0], explore=False), theirs[0], atol=1e-5)


def test_sac_update_matches_sb3(monkeypatch):
    task = registry.get_task("classic/Pendulum-v1")
    model = sb3.SAC(
        "MlpPolicy", make_env(task, 0), learning_rate=3e-4, batch_size=32, tau=0.005, gamma=0.99,
        ent_coef="auto",
        target_entropy="auto", policy_kwargs=dict(net_arch=[64, 64]), seed=0, device="cpu",
    )  # fmt: skip
    model.set_logger(configure(None, []))
    ours = agentspec.parse("sac:hidden=64x64,batch_size=32").build(3, 1, 1)
    hidden = _linears(model.actor.latent_pi)
    head_w = torch.cat([model.actor.mu.weight, model.actor.log_std.weight], dim=0)
    head_b = torch.cat([model.actor.mu.bias, model.actor.log_std.bias], dim=0)
    head = torch.nn.Linear(64, 2)
    with torch.no_grad():
        head.weight.copy_(head_w)
        head.bias.copy_(head_b)
    _load(ours.actor, 0, [*hidden, head])
    critics = [
        (ours.critic.net, 0, _linears(model.critic.qf0)),
        (ours.critic.net, 1, _linears(model.critic.qf1)),
        (ours.critic_target.net, 0, _linears(model.critic_target.qf0)),
        (ours.critic_target.net, 1, _linears(model.critic_target.qf1)),
    ]
    for mlp, member, lins in critics:
        _load(mlp, member, lins)

    # Both draw the standard normals of their samples in the same order and shapes (actions at s, then at
    # s'): feed SB3's Normal.rsample from a copy of our agent's generator.
    shared = torch.Generator()
    shared.set_state(ours.seed_axis.gens[0].get_state())

    def rsample(self, sample_shape=torch.Size()):  # noqa: B008
        shape = self._extended_shape(sample_shape)
        return self.loc + torch.randn(shape, generator=shared) * self.scale

    monkeypatch.setattr(torch.distributions.Normal, "rsample", rsample)
    # SB3 halves the summed critic MSE, we do not (as Fujimoto's TD3 and CleanRL); Adam is invariant to that
    # scale only up to its epsilon, so for an exact comparison SB3's loss is doubled here.
    mse = torch.nn.functional.mse_loss
    monkeypatch.setattr(sb3.sac.sac.F, "mse_loss", lambda a, b: 2 * mse(a, b))
    gen = torch.Generator().manual_seed(0)
    for step in range(6):
        b = random_batch(3, 1, 32, gen)
        samples = ReplayBufferSamples(b.obs, b.action, b.next_obs, b.terminated[:, None], b.reward[:, None])
        model.replay_buffer.sample = lambda *a, s=samples, **k: s  # type: ignore[method-assign]
        model.train(gradient_steps=1, batch_size=32)
        metrics = ours.update(b)
        log = model.logger.name_to_value
        assert metrics["critic_loss"] == pytest.approx(log["train/critic_loss"], rel=1e-4), step
        assert metrics["actor_loss"] == pytest.approx(log["train/actor_loss"], rel=1e-3, abs=1e-5), step
        assert metrics["alpha"] == pytest.approx(log["train/ent_coef"], rel=1e-5), step
        for mlp, member, lins in critics:
            assert _close(mlp, member, lins), (step, member, _maxdiff(mlp, member, lins))
    assert _close(ours.actor, 0, hidden)
    assert torch.allclose(ours.log_alpha, model.log_ent_coef.detach()[0], atol=1e-6)


def _maxdiff(mlp, member, lins):
    return [
        (
            float((mlp.weights[i][member] - lin.weight.T).abs().max()),
            float((mlp.biases[i][member, 0] - lin.bias).abs().max()),
        )
        for i, lin in enumerate(lins)
    ]
