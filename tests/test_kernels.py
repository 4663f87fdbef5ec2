"""Every fast path of viac_bench_agents.kernels against its eager reference: bitwise where the fast path is
meant to be exact, else to the tolerance each test states."""

from typing import Any

import pytest
import torch
from viac_bench_agents import kernels
from viac_bench_agents.nets import EnsembleMLP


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
