"""`check_operator`: an operator keeps the operator contract with every registered algorithm."""

from __future__ import annotations

from typing import Any

from viac_bench.contracts.errors import DuplicateNameError, PluginLoadError, ViacError
from viac_bench.core import agentspec, registry
from viac_bench.testing._shared import ConformanceError, conformance, nested
from viac_bench.testing.agents import check_agent
from viac_bench.testing.helpers import random_batch, team_kwargs, team_of


def check_operator(name: str, **kwargs: Any) -> None:
    """Check operator `name` (it may carry options: `softmax:n=4`) with every registered algorithm.

    For each algorithm: the operator itself, on that agent as its `ValueModel`: `next_value` gives a finite
    [B] tensor that carries no gradient, and `critic_loss` turns TD errors [n_critics, B] (for one and for two
    critics) into a finite scalar that a gradient flows back through; then `check_agent` (with `kwargs`) of
    the algorithm with this operator. Raises one `ConformanceError` listing the problems of every algorithm.
    """

    with conformance(f"operator {name}", "the operator contract", catch=False) as problems:
        for algo in registry.agents.names():
            spec = f"{algo}+{name}"
            try:
                _check_operator_on(spec, problems, **kwargs)
                check_agent(spec, **kwargs)
            except ConformanceError as exc:
                problems.append(nested(exc))
            except ViacError as exc:  # a bad option, or a plugin that does not load
                problems.append(f"{spec}: {type(exc).__name__}: {exc}")
                if not isinstance(exc, DuplicateNameError | PluginLoadError):
                    break  # the operator's own spec is bad: the same for every algorithm


def _value_batch(model: Any, batch: Any) -> Any:
    """A replay batch as `model` hands it to its operator: its `value_batch` where it has one (its device,
    seed axis and any axes of its own, such as itd3's agents), else the batch itself."""
    convert = getattr(model, "value_batch", None)
    return batch if convert is None else convert(batch)


def _check_operator_on(
    spec: str,
    problems: list[str],
    obs_dim: int = 5,
    act_dim: int = 2,
    seed: int = 0,
    batch_size: int = 32,
    **_: Any,
) -> None:
    """The operator of `spec` itself, on the agent of `spec` as its `ValueModel`: `next_value`, then
    `critic_loss`. Anything they raise is one more problem, noted among `problems`."""

    parsed = agentspec.parse(spec)
    team, obs_dim, act_dim = team_of(parsed, None, obs_dim, act_dim)
    where = f"{parsed.canonical}: operator"
    try:
        op = _check_next_value(parsed, team, obs_dim, act_dim, seed, batch_size, where, problems)
        _check_critic_loss(op, seed, batch_size, where, problems)
    except Exception as exc:  # noqa: BLE001 - a crash is one more broken promise
        problems.append(f"{where} raised {type(exc).__name__}: {exc}")


def _check_next_value(
    parsed: Any,
    team: Any,
    obs_dim: int,
    act_dim: int,
    seed: int,
    batch_size: int,
    where: str,
    problems: list[str],
) -> Any:
    """`next_value` on a random batch, as the agent hands it over, gives a finite tensor of the reward's
    shape that carries no gradient; on an agent with a seed axis, each seed's the one a one-seed agent gets.
    Returns the operator built (the one `_check_critic_loss` checks next)."""
    # lazy: torch, which the driver and the commands that never train do not import
    import torch

    # lazy: replay (torch) only for the checks that train
    from viac_bench.learning.buffer import stack_batches

    # An agent with a seed axis hands operators [S, B, ...] tensors: S = 2 here, and each seed's
    # bootstrap must be the one a one-seed agent gets from the same operator (no mixing across seeds).
    lead = parsed.supports_seed_axis
    seeds: list[int] = [seed, seed + 1] if lead else [seed]
    gen = torch.Generator().manual_seed(seed)
    batches = [random_batch(obs_dim, act_dim, batch_size, gen, team) for _ in seeds]
    op = registry.operators.get(parsed.operator).build(parsed.operator_config)
    build = registry.agents.get(parsed.algorithm).build
    model = build(obs_dim, act_dim, parsed.config, op, seeds if lead else seed, **team_kwargs(team))
    # As the agent hands it to its operator, the bootstrap of the reward's shape.
    batch = _value_batch(model, stack_batches(batches) if lead else batches[0])
    want = tuple(batch.reward.shape)
    v = op.next_value(model, batch)
    if not (isinstance(v, torch.Tensor) and v.shape == want):
        got = getattr(v, "shape", type(v))
        problems.append(f"{where}.next_value must give a tensor {list(want)} (the reward's shape), got {got}")
        return op
    if not bool(torch.isfinite(v).all()):
        problems.append(f"{where}.next_value gave non-finite values")
    if v.requires_grad:
        problems.append(f"{where}.next_value must carry no gradient (compute it under no_grad)")
    for k, s in enumerate(seeds if lead else []):
        op_k = registry.operators.get(parsed.operator).build(parsed.operator_config)
        alone = build(obs_dim, act_dim, parsed.config, op_k, s, **team_kwargs(team))
        v_k = op_k.next_value(alone, _value_batch(alone, stack_batches([batches[k]])))[0]
        if not torch.allclose(v[k], v_k, rtol=1e-4, atol=1e-5):
            problems.append(
                f"{where}.next_value of seed {k} of a two-seed agent differs from a one-seed "
                "agent's: it mixes the leading (seed) axis; read shapes from the right"
            )
    return op


def _check_critic_loss(op: Any, seed: int, batch_size: int, where: str, problems: list[str]) -> None:
    """`critic_loss` turns TD errors [n_critics, B], for one and for two critics, into a finite scalar that a
    finite, non-zero gradient flows back through."""
    # lazy: torch, which the driver and the commands that never train do not import
    import torch

    for critics in (1, 2):
        td = torch.randn(critics, batch_size, generator=torch.Generator().manual_seed(seed)).requires_grad_()
        loss = op.critic_loss(td)
        if not (isinstance(loss, torch.Tensor) and loss.dim() == 0 and bool(torch.isfinite(loss))):
            problems.append(f"{where}.critic_loss of [{critics}, B] must give a finite scalar, got {loss!r}")
            continue
        loss.backward()
        if td.grad is None or not bool(torch.isfinite(td.grad).all()) or not bool(td.grad.abs().sum() > 0):
            problems.append(
                f"{where}.critic_loss of [{critics}, B]: no finite gradient reaches the TD errors"
            )
