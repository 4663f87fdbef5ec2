"""The framework's fast paths, each beside its eager reference: the only module of viac_bench that calls a
private torch API.

Ground floor like `viac_bench.learning.targets`, which uses it (imports torch, nothing else of viac-bench).
Each fast
path computes what its reference computes in plain public torch, bitwise (tests/test_kernels.py), and says
in one line what it buys.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch


def lerp_(target: Sequence[torch.Tensor], source: Sequence[torch.Tensor], rate: float) -> None:
    """In place, ``target <- target + rate * (source - target)`` for every pair (reference `lerp_eager`).
    Buys: one foreach call for all pairs instead of one `lerp_` each."""
    torch._foreach_lerp_(list(target), list(source), rate)


def lerp_eager(target: Sequence[torch.Tensor], source: Sequence[torch.Tensor], rate: float) -> None:
    for t, s in zip(target, source, strict=True):
        t.lerp_(s, rate)
