"""The batched networks: each ensemble member is an ordinary MLP; actor losses build no critic gradients."""

import torch
from viac_bench_agents.nets import EnsembleMLP, TwinCritic


def test_ensemble_members_are_independent_mlps():
    g = torch.Generator().manual_seed(0)
    net = EnsembleMLP(3, [4, 8, 8, 2], g)
    x = torch.randn(5, 7, 4)
    out = net(x.unsqueeze(0))  # one input broadcast to all members
    assert out.shape == (3, 5, 7, 2)
    for m in range(3):
        h = x
        for i in range(3):
            h = h @ net.weights[i][m] + net.biases[i][m, 0]
            h = torch.relu(h) if i < 2 else h
        assert torch.allclose(out[m], h, atol=1e-6)
    per_member = net(torch.randn(3, 5, 4))  # or one input per member
    assert per_member.shape == (3, 5, 2)


def test_twin_critic_broadcasts_candidates_and_detaches_for_actor_losses():
    g = torch.Generator().manual_seed(0)
    critic = TwinCritic(3, 2, (16,), g)
    obs = torch.randn(6, 3)
    actions = torch.randn(4, 6, 2)  # 4 candidates per state
    q = critic(obs.unsqueeze(0), actions)
    assert q.shape == (2, 4, 6)
    assert torch.allclose(q[:, 1], critic(obs, actions[1]))

    a = torch.randn(6, 2, requires_grad=True)
    critic.q1(obs, a).sum().backward()
    assert a.grad is not None and a.grad.abs().sum() > 0
    assert all(p.grad is None for p in critic.parameters())
    critic.both_detached(obs, a).sum().backward()
    assert all(p.grad is None for p in critic.parameters())
