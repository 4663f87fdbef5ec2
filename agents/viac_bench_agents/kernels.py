"""The agents' fast paths, each beside its eager reference: the only module of the agents that calls a
private torch API or a compiled kernel.

Every fast path computes what its reference computes, in plain public torch: bitwise where its docstring
says so, else within the tolerance tests/test_kernels.py states (which checks each pair), and says in one
line what it buys. The networks (`nets`) and the agents call the fast names; the references are what those
calls mean. A private torch call stays only while `benchmarks/kernels_ab.py` measures its fast path at least
5% faster per update, clear of the machine's noise (benchmarks/results/kernels_ab.md, which also lists the
ones replaced by public torch).

- `fused_cpu_inference` / `fused_mlp`: a large no-grad CPU evaluation of `nets.batched_mlp` as fused oneDNN
  layers, with a compiled output layer for one output on bf16 activations (reference: `nets.batched_mlp`'s
  own layers, which grad mode and every other device take), to float (bf16 under autocast) tolerance; the
  compiled `output_layer` against `output_layer_eager` to float tolerance.
- `linear_cat`: a linear layer on a concatenation whose input gradient is computed only for the parts that
  take one (reference `linear_cat_eager`): the output and the weight and bias gradients bitwise, the parts'
  gradients the same sums (bitwise on the CPU measured for parts 256 wide, to float tolerance in the test:
  a narrow part, such as an action's 6 columns, may take another matmul kernel).
"""

from __future__ import annotations

import functools
import os
import warnings
from collections.abc import Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

# --- no-grad CPU evaluation of an ensemble MLP ----------------------------------------------------

#: Rows per member from which a no-grad evaluation on CPU takes `fused_mlp` (best-of-n's n x B candidates;
#: below this, at a 256 batch, the per-member calls cost more than they save).
FUSED_MIN_ROWS = 4096


def fused_cpu_inference(h: torch.Tensor) -> bool:
    """Whether `fused_mlp` may evaluate h [E or 1, M, in]: on CPU, without autograd, with oneDNN, and under
    bf16 autocast only where oneDNN computes in bf16 (not on a CPU without AVX-512, where it would fail)."""
    return (
        h.device.type == "cpu"
        and not torch.is_grad_enabled()
        and torch.backends.mkldnn.is_available()
        and hasattr(torch.ops.mkldnn, "_linear_pointwise")
        and (not _bf16_autocast() or _mkldnn_bf16())
    )


def _bf16_autocast() -> bool:
    return torch.is_autocast_enabled("cpu") and torch.get_autocast_dtype("cpu") == torch.bfloat16


@functools.cache
def _mkldnn_bf16() -> bool:
    """Whether oneDNN runs bf16 linear layers on this CPU."""
    return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())


def fused_mlp(params: Sequence[torch.Tensor], h: torch.Tensor) -> torch.Tensor:
    """`nets.batched_mlp` without autograd on CPU, as oneDNN linear layers with the bias and ReLU fused in,
    one member at a time: [E, M, out] for h [E or 1, M, in]; params [w0, b0, w1, b1, ...] as there.

    Buys: eager baddbmm first copies the broadcast bias into its [E, M, out] output and ReLU is a second
    pass over it (slow in bf16); here both are inside the matmul. Under CPU autocast to bf16 (best-of-n's
    ranking) the hidden layers compute in bf16 and the output layer in fp32, as in `nets.batched_mlp`."""
    dtype = torch.bfloat16 if _bf16_autocast() else h.dtype
    linear = torch.ops.mkldnn._linear_pointwise

    def layer(w: torch.Tensor, b: torch.Tensor, to: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
        return w.transpose(1, 2).to(to).contiguous(), b.reshape(b.shape[0], -1).to(to)

    hidden = [layer(w, b, dtype) for w, b in zip(params[0:-2:2], params[1:-2:2], strict=True)]
    w_out, b_out = layer(params[-2], params[-1], torch.float32)  # the output layer in fp32, as in batched_mlp
    x = h.to(dtype)
    out = []
    for e in range(params[0].shape[0]):
        y = x[e if x.shape[0] > 1 else 0]
        for w, b in hidden:
            y = linear(y, w[e], b[e], "relu", [], "")
        out.append(output_layer(y, w_out[e], b_out[e]))
    return torch.stack(out)


def output_layer(y: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """`fused_mlp`'s output layer in fp32, y [M, in] @ w.T [in, out] + b (reference `output_layer_eager`).

    Buys: for one output (a Q-value) on bf16 activations (best-of-n's ranking) it runs as one compiled kernel
    (`bf16_dot`) that reads the bf16 activations and accumulates in fp32, where the eager way first writes
    all of y as fp32 and reads it back. Its sums run in another order than oneDNN's, so its Q-values can
    differ from the eager layer's in the last bits of fp32 (the same precision: fp32 products and sums of the
    same bf16 inputs); without a C++ compiler, or with VIAC_BENCH_COMPILE=0, the eager layer is taken."""
    if y.dtype == torch.bfloat16 and w.shape[0] == 1:
        dot = _compiled_dot()
        if dot is not None:
            try:
                return dot(y, w, b)  # compiles on the first call
            except Exception as exc:  # noqa: BLE001 - any failure of the optional compiled path
                _give_up(exc)
    return output_layer_eager(y, w, b)


def output_layer_eager(y: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """y in fp32 through one oneDNN linear layer, as `fused_mlp`'s hidden layers (so it stays inside the
    fast path's kernels); plain `torch.nn.functional.linear` gives the same to float tolerance."""
    return torch.ops.mkldnn._linear_pointwise(y.float(), w, b, "none", [], "")


def bf16_dot(y: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """One output unit in fp32 on bf16 activations; torch.compile (inductor's C++ backend) fuses the cast, the
    product and the sum into one pass."""
    return (y.float() * w).sum(dim=-1, keepdim=True) + b


#: "dot": the compiled `bf16_dot` once tried (None: off or failed, the eager layer from then on).
_COMPILED: dict[str, Any] = {}


def _compiled_dot() -> Any:
    """The compiled `bf16_dot`, wrapped on first use; None when VIAC_BENCH_COMPILE=0 or after a failure."""
    if "dot" not in _COMPILED:
        _COMPILED["dot"] = None
        if os.environ.get("VIAC_BENCH_COMPILE", "1") != "0":
            try:
                _COMPILED["dot"] = torch.compile(bf16_dot, dynamic=True, fullgraph=True)
            except Exception as exc:  # noqa: BLE001 - e.g. a Python that torch.compile does not support
                _give_up(exc)
    return _COMPILED["dot"]


def _give_up(exc: Exception) -> None:
    """Take the eager output layer from now on, after one warning: the compiled kernel is an optimization,
    never a requirement (no C++ compiler, an unsupported Python, ...)."""
    _COMPILED["dot"] = None
    warnings.warn(
        f"viac_bench_agents: the compiled best-of-n output layer failed ({type(exc).__name__}: "
        f"{str(exc)[:200]}); using the eager one (set VIAC_BENCH_COMPILE=0 to skip the attempt)",
        RuntimeWarning,
        stacklevel=4,
    )


# --- a linear layer on a concatenation -----------------------------------------------------------------


def linear_cat(layer: nn.Linear, parts: Sequence[torch.Tensor]) -> torch.Tensor:
    """`layer(torch.cat(parts, -1))` for parts of one leading shape (reference `linear_cat_eager`).

    Buys: autograd computes a linear layer's gradient for all of its input and the concatenation's backward
    then drops the parts that take none; TD7's critics and actor concatenate fixed embeddings beside a part
    that learns, so 1/2 to 2/3 of that matmul is thrown away (0.18 of a td7 update's 2.72 GFLOP at its
    defaults). Here the gradient is computed for the parts that need one (`grad @ W[:, their columns]`).
    Taken in grad mode for 2-D parts of which some but not all need a gradient, outside autocast; anything
    else is the reference."""
    needs = [p.requires_grad for p in parts]
    if (
        torch.is_grad_enabled()
        and any(needs)
        and not all(needs)
        and all(p.dim() == 2 for p in parts)
        and not torch.is_autocast_enabled(parts[0].device.type)
    ):
        out: torch.Tensor = _LinearCat.apply(layer.weight, layer.bias, *parts)
        return out
    return linear_cat_eager(layer, parts)


def linear_cat_eager(layer: nn.Linear, parts: Sequence[torch.Tensor]) -> torch.Tensor:
    return layer(torch.cat(list(parts), dim=-1))


class _LinearCat(torch.autograd.Function):
    """F.linear(cat(parts), weight, bias) for 2-D parts, with autograd's own backward formulas for the
    weight (grad.T @ x) and the bias (grad summed over rows), and grad @ W[:, columns] for each part that
    needs it."""

    @staticmethod
    def forward(
        ctx: Any, weight: torch.Tensor, bias: torch.Tensor | None, *parts: torch.Tensor
    ) -> torch.Tensor:
        x = torch.cat(parts, dim=-1)
        ctx.save_for_backward(weight, x)
        ctx.widths = [p.shape[-1] for p in parts]
        return F.linear(x, weight, bias)

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        weight, x = ctx.saved_tensors
        needs = ctx.needs_input_grad
        grad_weight = grad.t().mm(x) if needs[0] else None
        grad_bias = grad.sum(0) if needs[1] else None
        grads: list[torch.Tensor | None] = []
        start = 0
        for need, width in zip(needs[2:], ctx.widths, strict=True):
            grads.append(grad.mm(weight[:, start : start + width]) if need else None)
            start += width
        return (grad_weight, grad_bias, *grads)
