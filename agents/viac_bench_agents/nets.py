"""Ensembles of MLPs as batched matmuls, and the pieces TD3 and SAC share (Adam, clones, state).

An `EnsembleMLP` holds E independent MLPs as weights [E, in, out] and evaluates all of them with one
`torch.baddbmm` per layer. Agents carry a leading seed axis S everywhere (S = 1 for an ordinary run; S > 1
when `--vectorize-seeds` trains S seeds in one process): the actor is an E = S ensemble and the twin critics
one E = 2S ensemble, ordered critic-major (member c * S + s is critic c of seed s), so both critics of all
seeds are one matmul per layer and the first critics alone are the contiguous slice [:S]. Members never mix,
so each seed's numbers are those of its own unbatched run (up to float reassociation). Every network can
also run with parameters passed in (`forward_with`): `pg` evaluates an improved copy of the actor that way,
and the actor loss reads the critics through detached weights, so it builds no gradient for critic weights.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import math
import os
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
import torch.optim.optimizer as _optim
from torch import nn

from viac_bench.buffer import Batch


class EnsembleMLP(nn.Module):
    """E MLPs `in -> hidden... -> out`, ReLU between layers: input [E or 1, *lead, in] -> [E, *lead, out]."""

    def __init__(
        self, members: int, sizes: Sequence[int], generators: Sequence[torch.Generator], groups: int = 1
    ) -> None:
        """`members` = groups x len(generators) MLPs; seed s's `groups` members are drawn from generators[s],
        in the order an unbatched (one-generator) ensemble draws them, and placed group-major (g * S + s)."""
        super().__init__()
        seeds = len(generators)
        if members != groups * seeds:
            raise ValueError(f"members={members} must be groups={groups} x seeds={seeds}")
        self.members, self.sizes = members, tuple(sizes)
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        draws = [self._draw(groups, sizes, g) for g in generators]  # per seed: [(w, b) per layer]
        for layer in range(len(sizes) - 1):
            w = torch.stack([d[layer][0] for d in draws], dim=1).flatten(0, 1)  # [G, S, ..] -> [G * S, ..]
            b = torch.stack([d[layer][1] for d in draws], dim=1).flatten(0, 1)
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(b))

    @staticmethod
    def _draw(
        groups: int, sizes: Sequence[int], generator: torch.Generator
    ) -> list[tuple[torch.Tensor, torch.Tensor]]:
        out = []
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:], strict=True):
            # torch.nn.Linear's default init, U(-1/sqrt(fan_in), 1/sqrt(fan_in)) for weights and biases,
            # as in Fujimoto's TD3 and SB3; drawn from the seed's own generator.
            bound = 1.0 / math.sqrt(fan_in)
            w = torch.empty(groups, fan_in, fan_out).uniform_(-bound, bound, generator=generator)
            b = torch.empty(groups, 1, fan_out).uniform_(-bound, bound, generator=generator)
            out.append((w, b))
        return out

    def params(self) -> list[torch.Tensor]:
        """Weights and biases interleaved, the order `forward_with` takes.

        Read from the ParameterLists' own dicts (insertion-ordered, always the live Parameters): iterating a
        ParameterList goes through `Module.__getattr__` once per entry, about 10 us for 3 layers, and an
        update asks for four or five of these lists."""
        return [
            p
            for pair in zip(self.weights._parameters.values(), self.biases._parameters.values(), strict=True)
            for p in pair
        ]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.forward_with(self.params(), x)

    def forward_with(self, params: Sequence[torch.Tensor], x: torch.Tensor) -> torch.Tensor:
        return batched_mlp(params, x)


def batched_mlp(params: Sequence[torch.Tensor], x: torch.Tensor) -> torch.Tensor:
    """E MLPs given as [w0, b0, w1, b1, ...] (w [E, in, out], b [E, 1, out]) on x [E or 1, *lead, in]."""
    members = params[0].shape[0]
    lead = x.shape[1:-1]
    h = x.reshape(x.shape[0], -1, x.shape[-1])
    if h.shape[1] >= FUSED_MIN_ROWS and _fused_cpu_inference(h):
        return _fused_mlp(params, h).reshape(members, *lead, params[-1].shape[-1])
    if h.shape[0] != members:
        h = h.expand(members, -1, -1)
    last = len(params) // 2 - 1
    for i in range(last):
        h = torch.baddbmm(params[2 * i + 1], h, params[2 * i]).relu_()  # in place: baddbmm keeps no output
    if torch.is_autocast_enabled(h.device.type):  # the output layer (Q-values, action means) stays fp32:
        with torch.autocast(h.device.type, enabled=False):  # bf16 would round a Q of 500 to steps of 2
            h = torch.baddbmm(params[-1], h.float(), params[-2])
    else:
        h = torch.baddbmm(params[-1], h, params[-2])
    return h.reshape(members, *lead, h.shape[-1])


def autocast(
    precision: str, device: torch.device | str = "cpu"
) -> torch.autocast | contextlib.nullcontext[None]:
    """The forward-pass context of an update in `precision` (OffPolicyConfig.precision): bf16 autocast, or
    nothing for fp32 (a disabled torch.autocast still costs about 4 us to enter and leave)."""
    if precision != "bf16":
        return contextlib.nullcontext()
    return torch.autocast(torch.device(device).type, dtype=torch.bfloat16)


#: Rows per member from which a no-grad evaluation on CPU takes `_fused_mlp` (best-of-n's n x B candidates;
#: below this, at a 256 batch, the per-member calls cost more than they save).
FUSED_MIN_ROWS = 4096


def _fused_cpu_inference(h: torch.Tensor) -> bool:
    return (
        h.device.type == "cpu"
        and not torch.is_grad_enabled()
        and torch.backends.mkldnn.is_available()
        and hasattr(torch.ops.mkldnn, "_linear_pointwise")
    )


def _fused_mlp(params: Sequence[torch.Tensor], h: torch.Tensor) -> torch.Tensor:
    """`batched_mlp` without autograd on CPU, as oneDNN linear layers with the bias and ReLU fused in, one
    member at a time: [E, M, out] for h [E or 1, M, in]. Eager baddbmm first copies the broadcast bias into
    its [E, M, out] output and ReLU is a second pass over it (slow in bf16): measured on this project's
    2-core CPU for two critics on 64 x 256 candidates, 7.2 -> 3.8 ms under bf16 autocast, 29 -> 19 ms in
    fp32. Under CPU autocast to bf16 (best-of-n's ranking) the hidden layers compute in bf16 and the output
    layer in fp32, as in `batched_mlp`."""
    bf16 = torch.is_autocast_enabled("cpu") and torch.get_autocast_dtype("cpu") == torch.bfloat16
    dtype = torch.bfloat16 if bf16 else h.dtype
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
        out.append(_output_layer(y, w_out[e], b_out[e]))
    return torch.stack(out)


def _output_layer(y: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """`_fused_mlp`'s output layer in fp32, y [M, in] @ w.T [in, out] + b. For one output (a Q-value) on bf16
    activations (best-of-n's ranking) it runs as one compiled kernel (`_bf16_dot`) that reads the bf16
    activations and accumulates in fp32: the eager way first writes all of y as fp32 (16 MB for 64 x 256
    candidates) and reads it back, 0.85 -> 0.24 ms per critic on this project's 2-core CPU. Its sums run in
    another order than oneDNN's, so its Q-values can differ from the eager path's in the last bits of fp32
    (the same precision: fp32 products and sums of the same bf16 inputs); without a C++ compiler, or with
    VIAC_BENCH_COMPILE=0, the eager way is taken."""
    if y.dtype == torch.bfloat16 and w.shape[0] == 1:
        dot = _compiled_dot()
        if dot is not None:
            try:
                return dot(y, w, b)  # compiles on the first call
            except Exception as exc:  # noqa: BLE001 - any failure of the optional compiled path
                _give_up(exc)
    return torch.ops.mkldnn._linear_pointwise(y.float(), w, b, "none", [], "")


def _bf16_dot(y: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """One output unit in fp32 on bf16 activations; torch.compile (inductor's C++ backend) fuses the cast, the
    product and the sum into one pass."""
    return (y.float() * w).sum(dim=-1, keepdim=True) + b


#: "dot": the compiled `_bf16_dot` once tried (None: off or failed, the eager layer from then on).
_COMPILED: dict[str, Any] = {}


def _compiled_dot() -> Any:
    """The compiled `_bf16_dot`, wrapped on first use; None when VIAC_BENCH_COMPILE=0 or after a failure."""
    if "dot" not in _COMPILED:
        _COMPILED["dot"] = None
        if os.environ.get("VIAC_BENCH_COMPILE", "1") != "0":
            try:
                _COMPILED["dot"] = torch.compile(_bf16_dot, dynamic=True, fullgraph=True)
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


class TwinCritic(nn.Module):
    """Two Q-networks per seed as one E=2S ensemble: [2, S, *lead] for obs [S, *lead, o] and actions
    [S, *lead, a] (obs and actions broadcast over *lead)."""

    def __init__(
        self, obs_dim: int, act_dim: int, hidden: Sequence[int], generators: Sequence[torch.Generator]
    ) -> None:
        super().__init__()
        self.seeds = len(generators)
        self.net = EnsembleMLP(2 * self.seeds, [obs_dim + act_dim, *hidden, 1], generators, groups=2)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.forward_with(self.net.params(), obs, action)

    def forward_with(
        self, params: Sequence[torch.Tensor], obs: torch.Tensor, action: torch.Tensor
    ) -> torch.Tensor:
        lead = obs.shape[:-1]
        if action.shape[:-1] == lead:  # the usual case; torch.broadcast_shapes alone costs about 9 us
            x = torch.cat([obs, action], dim=-1)
        else:
            lead = torch.broadcast_shapes(lead, action.shape[:-1])  # [S, 1, B] meets [S, n, B]
            x = torch.cat([obs.expand(*lead, obs.shape[-1]), action.expand(*lead, action.shape[-1])], dim=-1)
        groups = params[0].shape[0] // self.seeds  # 2: both critics; 1: the first alone
        if self.seeds > 1:  # members are critic-major: repeat the inputs once per critic (S = 1: broadcast)
            x = x.unsqueeze(0).expand(groups, *x.shape).reshape(groups * self.seeds, *lead[1:], x.shape[-1])
        return self.net.forward_with(params, x).reshape(groups, *lead)

    def q1(self, obs: torch.Tensor, action: torch.Tensor, detach_weights: bool = True) -> torch.Tensor:
        """The first critic alone, [S, *lead]; with `detach_weights` gradients reach only obs and action."""
        s = self.seeds
        params = [p[:s].detach() if detach_weights else p[:s] for p in self.net.params()]
        return self.forward_with(params, obs, action)[0]

    def both_detached(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Both critics [2, *lead] through detached weights (for actor losses)."""
        return self.forward_with([p.detach() for p in self.net.params()], obs, action)


def adam(params: Sequence[torch.Tensor], lr: float) -> torch.optim.Adam:
    """Fused Adam (one kernel for all parameters; available on CPU since torch 2.4)."""
    return torch.optim.Adam(list(params), lr=lr, fused=True)


def adam_step(*opts: torch.optim.Optimizer) -> None:
    """`opt.step()` for each Adam that `adam` built: the one fused kernel call torch's step makes for a single
    group on one device, without the Python around it (step hooks, profiler scope, regrouping by device and
    dtype: about 45 us of a 115 us step at these sizes; TD3 steps 1.5 times per update, SAC twice). The
    numbers are torch's, bitwise (tests/test_nets.py). Optimizers given together with the same
    hyperparameters and no parameter in common share one kernel call (the kernel treats every tensor on its
    own, so the numbers are those of separate steps; SAC steps its temperature with its actor). Anything this
    fast path does not cover (another optimizer, several groups, devices or dtypes, a parameter without
    gradient or state yet, hooks, a grad scaler, amsgrad, maximize) takes `opt.step()` itself."""
    fast: list[tuple[torch.optim.Optimizer, list[torch.Tensor]]] = []
    for opt in opts:
        params = _fast_adam_params(opt)
        if params is None:
            opt.step()
        else:
            fast.append((opt, params))
    if len(fast) > 1 and not _can_share_kernel(fast):
        for opt, params in fast:
            _fused_adam(params, [opt.state[p] for p in params], opt.param_groups[0])
    elif fast:
        params = [p for _, ps in fast for p in ps]
        states = [opt.state[p] for opt, ps in fast for p in ps]
        _fused_adam(params, states, fast[0][0].param_groups[0])


def _can_share_kernel(fast: Sequence[tuple[torch.optim.Optimizer, list[torch.Tensor]]]) -> bool:
    first = fast[0][0].param_groups[0]
    same = all(
        all(opt.param_groups[0][k] == first[k] for k in ("lr", "betas", "eps", "weight_decay"))
        for opt, _ in fast[1:]
    )
    params = [p for _, ps in fast for p in ps]
    device, dtype = params[0].device, params[0].dtype
    uniform = all(p.device == device and p.dtype == dtype for p in params)
    return same and uniform and len({id(p) for p in params}) == len(params)


def _fused_adam(params: list[torch.Tensor], states: list[dict[str, Any]], group: dict[str, Any]) -> None:
    steps = [s["step"] for s in states]
    beta1, beta2 = group["betas"]
    with torch.no_grad():
        torch._foreach_add_(steps, 1)
        torch._fused_adam_(
            params,
            [p.grad for p in params],
            [s["exp_avg"] for s in states],
            [s["exp_avg_sq"] for s in states],
            [],
            steps,
            amsgrad=False,
            lr=group["lr"],
            beta1=beta1,
            beta2=beta2,
            weight_decay=group["weight_decay"],
            eps=group["eps"],
            maximize=False,
            grad_scale=None,
            found_inf=None,
        )


def _fast_adam_params(opt: torch.optim.Optimizer) -> list[torch.Tensor] | None:
    """The parameters `adam_step` may step directly, or None where only `opt.step()` is right."""
    if type(opt) is not torch.optim.Adam or len(opt.param_groups) != 1:
        return None
    group = opt.param_groups[0]
    flags = ("amsgrad", "maximize", "capturable", "differentiable", "decoupled_weight_decay")
    if not group.get("fused") or any(group.get(f) for f in flags):
        return None
    if opt._optimizer_step_pre_hooks or opt._optimizer_step_post_hooks:
        return None
    if _optim._global_optimizer_pre_hooks or _optim._global_optimizer_post_hooks:
        return None
    if getattr(opt, "grad_scale", None) is not None or getattr(opt, "found_inf", None) is not None:
        return None
    if isinstance(group["lr"], torch.Tensor) or any(isinstance(b, torch.Tensor) for b in group["betas"]):
        return None
    params: list[torch.Tensor] = group["params"]
    first = params[0]
    for p in params:
        if p.grad is None or p not in opt.state or p.device != first.device or p.dtype != first.dtype:
            return None
        if p.grad.is_sparse or torch.is_complex(p):
            return None
    return params


def clear_grads(opt: torch.optim.Optimizer) -> None:
    """`opt.zero_grad(set_to_none=True)` without its profiler scope (the same effect: every grad None)."""
    for group in opt.param_groups:
        for p in group["params"]:
            p.grad = None


def optimizer_state(opt: torch.optim.Optimizer) -> dict[str, Any]:
    """A deep copy of an optimizer's state dict (its tensors keep changing in place after this call)."""
    return copy.deepcopy(opt.state_dict())


def load_optimizer_state(opt: torch.optim.Optimizer, state: dict[str, Any]) -> None:
    # load_state_dict keeps tensors it does not need to cast: copy, so loading twice from one dict is safe.
    opt.load_state_dict(copy.deepcopy(state))


def learner_state(owner: Any, nets: Sequence[str], opts: Sequence[str]) -> dict[str, Any]:
    """The checkpoint of an agent's networks, optimizers, operator and update count, by attribute name (a
    snapshot: every tensor cloned). `load_learner_state` restores it."""
    return {
        "nets": {k: clone_tree(getattr(owner, k).state_dict()) for k in nets},
        "optimizers": {k: optimizer_state(getattr(owner, k)) for k in opts},
        "operator": clone_tree(owner.operator.state_dict()),
        "updates": owner.updates,
    }


def load_learner_state(owner: Any, nets: Sequence[str], opts: Sequence[str], state: dict[str, Any]) -> None:
    for k in nets:
        getattr(owner, k).load_state_dict(state["nets"][k])
    for k in opts:
        load_optimizer_state(getattr(owner, k), state["optimizers"][k])
    owner.operator.load_state_dict(state["operator"])
    owner.updates = int(state["updates"])


def clone_tree(tree: Any) -> Any:
    """Tensors cloned (detached) inside nested dicts and lists: a snapshot of live state."""
    if isinstance(tree, torch.Tensor):
        return tree.detach().clone()
    if isinstance(tree, dict):
        return {k: clone_tree(v) for k, v in tree.items()}
    if isinstance(tree, list | tuple):
        return type(tree)(clone_tree(v) for v in tree)
    return tree


class SeedAxis:
    """The seed axis an agent carries: one generator per seed, the S-leading reshapes and per-seed noise.

    An ordinary run is S = 1 and keeps the public shapes of `viac_bench.api.Agent` (act on [obs_dim],
    update on a [B] batch, float metrics); with S > 1 every public input and output gains a leading [S]
    axis and metrics are lists of S floats.
    """

    def __init__(self, seed: int | Sequence[int], device: torch.device | str = "cpu") -> None:
        seeds = [int(seed)] if isinstance(seed, int) else [int(s) for s in seed]
        if not seeds:
            raise ValueError("an agent needs at least one seed")
        self.seeds = seeds
        self.size = len(seeds)
        self.device = torch.device(device)
        self.init_gens = [torch.Generator().manual_seed(s) for s in seeds]
        """Draw the initial weights (on the CPU, so every device starts from the same networks)."""
        self.gens = (
            self.init_gens
            if self.device.type == "cpu"  # one stream per seed: init, then noise (as before devices existed)
            else [torch.Generator(device=self.device).manual_seed(s) for s in seeds]
        )
        """Draw every later random number (noise, samples) on the agent's device."""

    def tensor(self, x: Any) -> torch.Tensor:
        """A float32 tensor on the agent's device from a numpy array or a tensor (no copy where it fits)."""
        return torch.as_tensor(x, dtype=torch.float32, device=self.device)

    def numpy(self, x: torch.Tensor) -> np.ndarray:
        """x as a numpy array (on the CPU: a view, no copy; `.cpu()` there would still cost a dispatch)."""
        return x.numpy() if x.device.type == "cpu" else x.cpu().numpy()

    def lead(self, x: torch.Tensor, feature_dims: int = 1) -> torch.Tensor:
        """x with the seed axis first: [S, -1, *features] (a view; S = 1 adds the axis)."""
        return x.reshape(self.size, -1, *x.shape[x.dim() - feature_dims :])

    def batch(self, batch: Batch) -> Batch:
        """A [B] batch as [1, B] for S = 1; an [S, B] batch unchanged."""
        if batch.reward.dim() == 2:
            return batch
        return Batch(**{f.name: getattr(batch, f.name).unsqueeze(0) for f in dataclasses.fields(batch)})

    def randn(self, shape: Sequence[int]) -> torch.Tensor:
        """Standard normal noise [S, *shape[1:]]: seed s's slice drawn from seed s's generator, so it is
        the noise its unbatched run draws."""
        dev = self.device
        if self.size == 1:
            return torch.randn(tuple(shape), generator=self.gens[0], device=dev)
        return torch.stack([torch.randn(tuple(shape[1:]), generator=g, device=dev) for g in self.gens])

    @torch.no_grad()
    def loss_per_seed(
        self, loss_fn: Any, total: torch.Tensor, q: torch.Tensor, target: torch.Tensor
    ) -> torch.Tensor:
        """The critic loss of each seed [S] (for metrics): `total` itself when S = 1, else `loss_fn` on each
        seed's TD errors [2, 1, B] (q [2, S, B], target [S, B])."""
        if self.size == 1:
            return total.detach().reshape(1)
        td = target.unsqueeze(0) - q.detach()
        return torch.stack([loss_fn(td[:, s : s + 1]) for s in range(self.size)])

    def per_seed(self, x: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        """A per-seed value [S] shaped to broadcast against `like` [S, ...]."""
        return x.reshape(self.size, *([1] * (like.dim() - 1)))

    def metrics(self, values: dict[str, torch.Tensor]) -> dict[str, Any]:
        """Per-seed metric tensors [S] as floats (S = 1) or lists of S floats (one `tolist` for all)."""
        keys = list(values)
        with torch.no_grad():  # no graph, so no detach per metric (each op counts: see `EnsembleMLP.params`)
            rows = torch.stack([v.reshape(self.size) for v in values.values()])
        rows = (rows if rows.dtype == torch.float32 else rows.float()).tolist()
        if self.size == 1:
            return {k: row[0] for k, row in zip(keys, rows, strict=True)}
        return dict(zip(keys, rows, strict=True))

    def state_dict(self) -> list[torch.Tensor]:
        return [g.get_state() for g in self.gens]

    def load_state_dict(self, state: Any) -> None:
        states = [state] if isinstance(state, torch.Tensor) else list(state)  # one tensor: older checkpoints
        if len(states) != self.size:
            raise ValueError(f"checkpoint has RNG state for {len(states)} seeds, this agent has {self.size}")
        for g, st in zip(self.gens, states, strict=True):
            if st.numel() != g.get_state().numel():
                raise ValueError(
                    f"checkpoint's RNG state was saved on another kind of device than this agent's "
                    f"{self.device.type}: resume it with the device it was trained on (--device)"
                )
            g.set_state(st)


def mean_per_seed(x: torch.Tensor) -> torch.Tensor:
    """[S, ...] -> [S]: the mean over everything but the seed axis."""
    return x.reshape(x.shape[0], -1).mean(dim=1)
