"""The batched networks: each ensemble member is an ordinary MLP; members of several seeds are the members
one-seed networks draw; actor losses build no critic gradients."""

import copy
from typing import Any

import pytest
import torch
from viac_bench_agents import nets
from viac_bench_agents.nets import EnsembleMLP, TwinCritic, adam, adam_step, clear_grads


def test_ensemble_members_are_independent_mlps():
    g = torch.Generator().manual_seed(0)
    net = EnsembleMLP(3, [4, 8, 8, 2], [g], groups=3)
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


def test_members_of_several_seeds_are_those_of_one_seed_networks():
    """Seed s's members are drawn from seed s's generator as a one-seed network draws them, placed
    group-major (member g * S + s): a critic pair of 3 seeds is the 3 one-seed critic pairs interleaved."""
    seeds = [4, 9, 2]
    stacked = EnsembleMLP(6, [3, 5, 1], [torch.Generator().manual_seed(s) for s in seeds], groups=2)
    for k, s in enumerate(seeds):
        alone = EnsembleMLP(2, [3, 5, 1], [torch.Generator().manual_seed(s)], groups=2)
        for mine, theirs in zip(stacked.params(), alone.params(), strict=True):
            assert torch.equal(mine[k], theirs[0]) and torch.equal(mine[3 + k], theirs[1])


def test_twin_critic_broadcasts_candidates_and_detaches_for_actor_losses():
    critic = TwinCritic(3, 2, (16,), [torch.Generator().manual_seed(0)])
    obs = torch.randn(1, 6, 3)  # [S=1, B, o]
    actions = torch.randn(1, 4, 6, 2)  # 4 candidates per state
    q = critic(obs.unsqueeze(-3), actions)
    assert q.shape == (2, 1, 4, 6)
    assert torch.allclose(q[:, :, 1], critic(obs, actions[:, 1]))

    a = torch.randn(1, 6, 2, requires_grad=True)
    critic.q1(obs, a).sum().backward()
    assert a.grad is not None and a.grad.abs().sum() > 0
    assert all(p.grad is None for p in critic.parameters())
    critic.both_detached(obs, a).sum().backward()
    assert all(p.grad is None for p in critic.parameters())


def test_twin_critic_of_two_seeds_evaluates_each_seed_with_its_own_critics():
    gens = [torch.Generator().manual_seed(s) for s in (1, 2)]
    both = TwinCritic(3, 2, (16,), gens)
    obs, act = torch.randn(2, 5, 3), torch.randn(2, 5, 2)
    q = both(obs, act)  # [2 critics, 2 seeds, B]
    for k, s in enumerate((1, 2)):
        alone = TwinCritic(3, 2, (16,), [torch.Generator().manual_seed(s)])
        assert torch.allclose(q[:, k], alone(obs[k : k + 1], act[k : k + 1])[:, 0], atol=1e-6)
        assert torch.allclose(both.q1(obs, act)[k], alone.q1(obs[k : k + 1], act[k : k + 1])[0], atol=1e-6)


def test_large_no_grad_evaluations_take_the_fused_path_with_the_same_values():
    """Best-of-n's candidate evaluation (no grad, >= FUSED_MIN_ROWS rows) runs as fused oneDNN layers on
    CPU; it must give the eager path's numbers (the eager path is what grad mode takes): fp32 to float
    tolerance, under bf16 autocast to bf16's, with the output layer in fp32 on both paths."""
    net = EnsembleMLP(4, [7, 32, 32, 1], [torch.Generator().manual_seed(3)], groups=4)
    for x in (torch.randn(1, nets.FUSED_MIN_ROWS + 5, 7), torch.randn(4, nets.FUSED_MIN_ROWS, 7)):
        assert not nets._fused_cpu_inference(x)  # grad mode: never fused
        for bf16 in (False, True):
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                eager = net(x).detach()
                with torch.no_grad():
                    assert nets._fused_cpu_inference(x)  # this torch has oneDNN: the test covers the path
                    fused = net(x)
            assert fused.dtype == eager.dtype == torch.float32
            tol = 0.02 if bf16 else 1e-5
            assert torch.allclose(fused, eager, atol=tol, rtol=tol), (bf16, (fused - eager).abs().max())
        net(x).sum().backward()  # with grad: the eager path, gradients reach the weights
        assert net.weights[0].grad is not None


def test_output_layer_stays_fp32_under_bf16_autocast():
    """A Q of about 500 in bf16 would be rounded to steps of 2: the last layer runs in fp32."""
    net = EnsembleMLP(2, [3, 16, 1], [torch.Generator().manual_seed(0)], groups=2)
    with torch.no_grad():
        net.biases[-1].fill_(500.0)
    x = torch.randn(1, 8, 3)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        q = net(x)
    assert q.dtype == torch.float32
    assert torch.allclose(q, net(x), atol=0.5)  # hidden layers in bf16: close to fp32, not rounded to 2
    assert not torch.equal(q, q.round())


def _adam_pair(fused: bool = True) -> tuple[list[torch.Tensor], list[torch.Tensor], Any, Any]:
    gen = torch.Generator().manual_seed(0)
    ours = [torch.randn(2, 5, 7, generator=gen).requires_grad_(True), torch.randn(2, 1, 7, generator=gen)]
    ours[1].requires_grad_(True)
    theirs = [p.detach().clone().requires_grad_(True) for p in ours]
    make = adam if fused else (lambda ps, lr: torch.optim.Adam(ps, lr=lr))
    return ours, theirs, make(ours, 1e-2), make(theirs, 1e-2)


def _step_both(
    ours: list[torch.Tensor], theirs: list[torch.Tensor], opt_ours: Any, opt_theirs: Any, seed: int = 0
) -> None:
    gen = torch.Generator().manual_seed(seed)
    for _ in range(5):
        for p, q in zip(ours, theirs, strict=True):
            q.grad = torch.randn(q.shape, generator=gen)
            p.grad = q.grad.clone()
        adam_step(opt_ours)
        opt_theirs.step()
        clear_grads(opt_ours)
        assert all(p.grad is None for p in ours)
        opt_theirs.zero_grad(set_to_none=True)


def test_adam_step_is_torchs_fused_step_bitwise_from_the_first_step_and_after_a_reload():
    ours, theirs, opt_ours, opt_theirs = _adam_pair()
    _step_both(ours, theirs, opt_ours, opt_theirs)  # step 1 has no state yet: torch's own step builds it
    for p in ours:
        p.grad = torch.ones_like(p)
    assert nets._fast_adam_params(opt_ours) is not None  # the later steps took the fast path
    opt_ours.load_state_dict(copy.deepcopy(opt_theirs.state_dict()))  # fresh state tensors
    _step_both(ours, theirs, opt_ours, opt_theirs, seed=1)
    opt_ours.param_groups[0]["lr"] = opt_theirs.param_groups[0]["lr"] = 3e-3  # a changed lr is read
    _step_both(ours, theirs, opt_ours, opt_theirs, seed=2)
    for p, q in zip(ours, theirs, strict=True):
        assert torch.equal(p, q)
        for key in ("step", "exp_avg", "exp_avg_sq"):
            assert torch.equal(opt_ours.state[p][key], opt_theirs.state[q][key])
    assert float(opt_ours.state[ours[0]]["step"]) == 15


def test_adam_step_leaves_what_it_does_not_cover_to_torch():
    ours, theirs, opt_ours, opt_theirs = _adam_pair(fused=False)  # not fused: torch's foreach step
    _step_both(ours, theirs, opt_ours, opt_theirs)
    assert all(torch.equal(p, q) for p, q in zip(ours, theirs, strict=True))
    ours, theirs, opt_ours, opt_theirs = _adam_pair()
    calls: list[int] = []
    opt_ours.register_step_post_hook(lambda *_: calls.append(1))  # hooks run: torch's step, not the fast one
    _step_both(ours, theirs, opt_ours, opt_theirs)
    for p in ours:
        p.grad = torch.ones_like(p)
    assert nets._fast_adam_params(opt_ours) is None
    assert len(calls) == 5 and all(torch.equal(p, q) for p, q in zip(ours, theirs, strict=True))


def test_adam_step_of_several_optimizers_equals_their_own_steps_bitwise():
    """Optimizers stepped together share one fused kernel call when their hyperparameters agree (SAC's actor
    and temperature); with another lr each keeps its own. Either way each moves as its own torch step."""
    for lr_b in (1e-2, 3e-3):  # 1e-2: one shared call; 3e-3: separate calls
        a, a_ref, opt_a, opt_a_ref = _adam_pair()
        gen = torch.Generator().manual_seed(7)
        b = [torch.randn(3, generator=gen).requires_grad_(True)]
        b_ref = [b[0].detach().clone().requires_grad_(True)]
        opt_b, opt_b_ref = adam(b, lr_b), adam(b_ref, lr_b)
        assert nets._can_share_kernel([(opt_a, a), (opt_b, b)]) == (lr_b == 1e-2)
        for _ in range(4):  # the first step builds the state through torch's own step
            for p, q in zip(a + b, a_ref + b_ref, strict=True):
                q.grad = torch.randn(q.shape, generator=gen)
                p.grad = q.grad.clone()
            adam_step(opt_a, opt_b)
            opt_a_ref.step()
            opt_b_ref.step()
        for p, q in zip(a + b, a_ref + b_ref, strict=True):
            assert torch.equal(p, q)
        assert float(opt_b.state[b[0]]["step"]) == 4


def test_best_of_n_output_layer_is_one_compiled_fp32_kernel_and_falls_back_to_eager(monkeypatch):
    """On bf16 activations with one output (best-of-n's ranking), `_fused_mlp`'s output layer is a compiled
    kernel that reads bf16 and sums in fp32: fp32's numbers up to the order of the sums. If compiling
    fails it warns once and takes the eager fp32 layer; VIAC_BENCH_COMPILE=0 skips the attempt."""
    gen = torch.Generator().manual_seed(0)
    y = torch.randn(nets.FUSED_MIN_ROWS, 64, generator=gen).relu_().bfloat16()
    w, b = torch.randn(1, 64, generator=gen), torch.full((1,), 300.0)
    eager = torch.ops.mkldnn._linear_pointwise(y.float(), w, b, "none", [], "")
    monkeypatch.delitem(nets._COMPILED, "dot", raising=False)
    monkeypatch.setenv("VIAC_BENCH_COMPILE", "1")
    compiled = nets._output_layer(y, w, b)
    assert nets._COMPILED["dot"] is not None  # compiled and ran (a C++ compiler is on this machine)
    assert compiled.dtype == torch.float32 and compiled.shape == eager.shape
    assert torch.allclose(compiled, eager, rtol=1e-6, atol=1e-4)
    assert not torch.equal(compiled, compiled.bfloat16().float())  # not rounded to bf16 anywhere

    def broken(*_: Any) -> torch.Tensor:
        raise RuntimeError("no C++ compiler")

    monkeypatch.setitem(nets._COMPILED, "dot", broken)
    with pytest.warns(RuntimeWarning, match="no C\\+\\+ compiler"):
        assert torch.equal(nets._output_layer(y, w, b), eager)
    assert nets._COMPILED["dot"] is None  # given up: later calls take the eager layer without warning
    monkeypatch.delitem(nets._COMPILED, "dot")
    monkeypatch.setenv("VIAC_BENCH_COMPILE", "0")
    assert torch.equal(nets._output_layer(y, w, b), eager) and nets._COMPILED["dot"] is None
