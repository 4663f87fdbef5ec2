"""Every fast path of viac_bench.learning.kernels and viac_bench_agents.kernels against its eager reference:
bitwise
where the fast path is meant to be exact, else to the tolerance each test states."""

import copy
from typing import Any

import pytest
import torch
from viac_bench_agents import kernels
from viac_bench_agents.kernels import adam_step, adam_step_eager, clear_grads, clear_grads_eager
from viac_bench_agents.nets import EnsembleMLP
from viac_bench_agents.training import adam

from viac_bench.learning import kernels as framework_kernels


def _tensors(
    seed: int, shapes: tuple[tuple[int, ...], ...] = ((2, 5, 7), (2, 1, 7), (3,))
) -> list[torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    return [torch.randn(s, generator=gen) for s in shapes]


def test_lerp_is_its_eager_reference_bitwise():
    fast, eager, source = _tensors(0), _tensors(0), _tensors(1)
    for rate in (0.005, 0.7):  # lerp takes another formula from weight 0.5 on: both sides of it
        framework_kernels.lerp_(fast, source, rate)
        framework_kernels.lerp_eager(eager, source, rate)
        assert all(torch.equal(f, e) for f, e in zip(fast, eager, strict=True))
    assert not torch.equal(fast[0], _tensors(0)[0])  # moved


def test_copy_is_its_eager_reference_bitwise():
    fast, eager, source = _tensors(0), _tensors(0), _tensors(1)
    kernels.copy_(fast, source)
    kernels.copy_eager(eager, source)
    assert all(torch.equal(f, e) and torch.equal(f, s) for f, e, s in zip(fast, eager, source, strict=True))


def test_parameters_are_the_parameter_lists_own_entries():
    net = EnsembleMLP(2, [3, 4, 4, 1], [torch.Generator().manual_seed(0)], groups=2)
    for plist in (net.weights, net.biases):
        fast, eager = kernels.parameters(plist), kernels.parameters_eager(plist)
        assert len(fast) == 3 and all(f is e for f, e in zip(fast, eager, strict=True))


def test_large_no_grad_evaluations_take_the_fused_path_with_the_same_values():
    """Best-of-n's candidate evaluation (no grad, >= FUSED_MIN_ROWS rows) runs as fused oneDNN layers on
    CPU; it must give the eager path's numbers (the eager path is what grad mode takes): fp32 to float
    tolerance, under bf16 autocast to bf16's, with the output layer in fp32 on both paths."""
    net = EnsembleMLP(4, [7, 32, 32, 1], [torch.Generator().manual_seed(3)], groups=4)
    for x in (torch.randn(1, kernels.FUSED_MIN_ROWS + 5, 7), torch.randn(4, kernels.FUSED_MIN_ROWS, 7)):
        assert not kernels.fused_cpu_inference(x)  # grad mode: never fused
        for bf16 in (False, True):
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                eager = net(x).detach()
                with torch.no_grad():
                    if bf16 and not kernels._mkldnn_bf16():  # a CPU without oneDNN's bf16 (no AVX-512):
                        assert not kernels.fused_cpu_inference(x)  # the network's own layers instead
                        assert torch.equal(net(x), eager)
                        continue
                    assert kernels.fused_cpu_inference(x)  # this torch has oneDNN: the test covers the path
                    fused = kernels.fused_mlp(net.params(), x)
                    assert torch.equal(net(x), fused)  # and the network takes it
            assert fused.dtype == eager.dtype == torch.float32
            tol = 0.02 if bf16 else 1e-5
            assert torch.allclose(fused, eager, atol=tol, rtol=tol), (bf16, (fused - eager).abs().max())
        net(x).sum().backward()  # with grad: the eager path, gradients reach the weights
        assert net.weights[0].grad is not None


@pytest.mark.slow
def test_best_of_n_output_layer_is_one_compiled_fp32_kernel_and_falls_back_to_eager(monkeypatch):
    """On bf16 activations with one output (best-of-n's ranking), `fused_mlp`'s output layer is a compiled
    kernel that reads bf16 and sums in fp32: fp32's numbers up to the order of the sums. If compiling
    fails it warns once and takes the eager fp32 layer; VIAC_BENCH_COMPILE=0 skips the attempt."""
    gen = torch.Generator().manual_seed(0)
    y = torch.randn(kernels.FUSED_MIN_ROWS, 64, generator=gen).relu_().bfloat16()
    w, b = torch.randn(1, 64, generator=gen), torch.full((1,), 300.0)
    eager = kernels.output_layer_eager(y, w, b)
    assert torch.allclose(eager, torch.nn.functional.linear(y.float(), w, b), rtol=1e-6, atol=1e-4)
    monkeypatch.delitem(kernels._COMPILED, "dot", raising=False)
    monkeypatch.setenv("VIAC_BENCH_COMPILE", "1")
    compiled = kernels.output_layer(y, w, b)
    assert kernels._COMPILED["dot"] is not None  # compiled and ran (a C++ compiler is on this machine)
    assert compiled.dtype == torch.float32 and compiled.shape == eager.shape
    assert torch.allclose(compiled, eager, rtol=1e-6, atol=1e-4)
    assert not torch.equal(compiled, compiled.bfloat16().float())  # not rounded to bf16 anywhere

    def broken(*_: Any) -> torch.Tensor:
        raise RuntimeError("no C++ compiler")

    monkeypatch.setitem(kernels._COMPILED, "dot", broken)
    with pytest.warns(RuntimeWarning, match="no C\\+\\+ compiler"):
        assert torch.equal(kernels.output_layer(y, w, b), eager)
    assert kernels._COMPILED["dot"] is None  # given up: later calls take the eager layer without warning
    monkeypatch.delitem(kernels._COMPILED, "dot")
    monkeypatch.setenv("VIAC_BENCH_COMPILE", "0")
    assert torch.equal(kernels.output_layer(y, w, b), eager) and kernels._COMPILED["dot"] is None


def _adam_pair(fused: bool = True) -> tuple[list[torch.Tensor], list[torch.Tensor], Any, Any]:
    ours = [p.requires_grad_(True) for p in _tensors(0, ((2, 5, 7), (2, 1, 7)))]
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
        adam_step_eager(opt_theirs)
        clear_grads(opt_ours)
        clear_grads_eager(opt_theirs)
        assert all(p.grad is None for p in ours + theirs)


def test_adam_step_is_torchs_fused_step_bitwise_from_the_first_step_and_after_a_reload():
    ours, theirs, opt_ours, opt_theirs = _adam_pair()
    _step_both(ours, theirs, opt_ours, opt_theirs)  # step 1 has no state yet: torch's own step builds it
    for p in ours:
        p.grad = torch.ones_like(p)
    assert kernels._fast_adam_params(opt_ours) is not None  # the later steps took the fast path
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
    assert kernels._fast_adam_params(opt_ours) is None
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
        assert kernels._can_share_kernel([(opt_a, a), (opt_b, b)]) == (lr_b == 1e-2)
        for _ in range(4):  # the first step builds the state through torch's own step
            for p, q in zip(a + b, a_ref + b_ref, strict=True):
                q.grad = torch.randn(q.shape, generator=gen)
                p.grad = q.grad.clone()
            adam_step(opt_a, opt_b)
            adam_step_eager(opt_a_ref, opt_b_ref)
        for p, q in zip(a + b, a_ref + b_ref, strict=True):
            assert torch.equal(p, q)
        assert float(opt_b.state[b[0]]["step"]) == 4


@pytest.mark.parametrize("needs", [(True, False, False), (False, True, False), (True, False, True)])
def test_linear_cat_is_its_eager_reference(needs):
    """The output and the weight and bias gradients bitwise (the same calls autograd makes), the parts'
    gradients the same sums over the layer's outputs (bitwise where the matmul kernel's order does not depend
    on how many columns it computes, as on the CPUs measured); no gradient for the parts that take none."""
    gen = torch.Generator().manual_seed(0)
    layer = torch.nn.Linear(5 + 3 + 4, 6)
    grad_out = torch.randn(7, 6, generator=gen)
    parts = [torch.randn(7, w, generator=gen) for w in (5, 3, 4)]
    results = []
    for fn in (kernels.linear_cat, kernels.linear_cat_eager):
        layer.zero_grad(set_to_none=True)
        xs = [p.clone().requires_grad_(n) for p, n in zip(parts, needs, strict=True)]
        y = fn(layer, xs)
        y.backward(grad_out)
        results.append((y.detach(), layer.weight.grad, layer.bias.grad, [x.grad for x in xs]))
    (y, gw, gb, gx), (y_ref, gw_ref, gb_ref, gx_ref) = results
    assert torch.equal(y, y_ref) and torch.equal(gw, gw_ref) and torch.equal(gb, gb_ref)
    for g, g_ref, need in zip(gx, gx_ref, needs, strict=True):
        assert (g is None) == (not need) == (g_ref is None)
        if need:
            assert torch.allclose(g, g_ref, rtol=1e-6, atol=1e-6)


def test_linear_cat_takes_the_reference_where_it_saves_nothing():
    """Without grad, with every part or no part needing one, or with 3-D parts: the plain layer."""
    layer = torch.nn.Linear(4, 2)
    a, b = torch.randn(3, 2), torch.randn(3, 2, requires_grad=True)
    with torch.no_grad():
        assert kernels.linear_cat(layer, [a, b]).grad_fn is None
    assert type(kernels.linear_cat(layer, [a, a]).grad_fn).__name__ == "AddmmBackward0"
    assert type(kernels.linear_cat(layer, [b, b]).grad_fn).__name__ == "AddmmBackward0"
    assert type(kernels.linear_cat(layer, [a[None], b[None]]).grad_fn).__name__ == "ViewBackward0"
    assert type(kernels.linear_cat(layer, [a, b]).grad_fn).__name__ == "_LinearCatBackward"
