"""The seed axis TD3 and SAC carry: one generator per seed, the S-leading reshapes, per-seed noise and
metrics (S = 1 for an ordinary run; S > 1 when `--vectorize-seeds` trains S seeds in one process)."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from viac_bench.contracts import Batch


class SeedAxis:
    """The seed axis an agent carries: one generator per seed, the S-leading reshapes and per-seed noise.

    An ordinary run is S = 1 and keeps the public shapes of `viac_bench.contracts.Agent` (act on [obs_dim],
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
            if self.device.type == "cpu"  # on the CPU one stream per seed: init, then noise
            else [torch.Generator(device=self.device).manual_seed(s) for s in seeds]
        )
        """Draw every later random number (noise, samples) on the agent's device."""

    def tensor(self, x: Any) -> torch.Tensor:
        """A float32 tensor on the agent's device from a numpy array or a tensor (no copy where it fits)."""
        return torch.as_tensor(x, dtype=torch.float32, device=self.device)

    def numpy(self, x: torch.Tensor) -> np.ndarray:
        """x as a numpy array (on the CPU: a view, no copy)."""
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
    def loss_per_seed(self, loss_fn: Any, total: torch.Tensor, td_error: torch.Tensor) -> torch.Tensor:
        """The critic loss of each seed [S] (for metrics): `total` itself when S = 1, else `loss_fn` on each
        seed's TD errors [2, 1, ..., B] (td_error [2, S, ..., B], the errors `total` was made of)."""
        if self.size == 1:
            return total.detach().reshape(1)
        td = td_error.detach()
        return torch.stack([loss_fn(td[:, s : s + 1]) for s in range(self.size)])

    def per_seed(self, x: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        """A per-seed value [S] shaped to broadcast against `like` [S, ...]."""
        return x.reshape(self.size, *([1] * (like.dim() - 1)))

    def metrics(self, values: dict[str, torch.Tensor]) -> dict[str, Any]:
        """Per-seed metric tensors [S] as floats (S = 1) or lists of S floats (one `tolist` for all)."""
        keys = list(values)
        with torch.no_grad():  # no graph, so no detach per metric
            stacked = torch.stack([v.reshape(self.size) for v in values.values()])
        rows = (stacked if stacked.dtype == torch.float32 else stacked.float()).tolist()
        if self.size == 1:
            return {k: row[0] for k, row in zip(keys, rows, strict=True)}
        return dict(zip(keys, rows, strict=True))

    def state_dict(self) -> list[torch.Tensor]:
        return [g.get_state() for g in self.gens]

    def load_state_dict(self, state: Any) -> None:
        """The generators' states from `state_dict`: a list of one state per seed."""
        if not isinstance(state, list | tuple):
            raise ValueError(f"checkpoint's RNG state is a {type(state).__name__}, not one state per seed")
        if len(state) != self.size:
            raise ValueError(f"checkpoint has RNG state for {len(state)} seeds, this agent has {self.size}")
        for g, st in zip(self.gens, state, strict=True):
            if st.numel() != g.get_state().numel():
                raise ValueError(
                    f"checkpoint's RNG state was saved on another kind of device than this agent's "
                    f"{self.device.type}: resume it with the device it was trained on (--device)"
                )
            g.set_state(st)


def mean_per_seed(x: torch.Tensor) -> torch.Tensor:
    """[S, ...] -> [S]: the mean over everything but the seed axis."""
    return x.reshape(x.shape[0], -1).mean(dim=1)
