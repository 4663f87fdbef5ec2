"""The same run key, run again on the same machine and commit, stores the same numbers: every stored field
but the timings (`contents_without_timings`), evaluations and training metrics included."""

from __future__ import annotations

from pathlib import Path

import pytest
from run_helpers import TINY, drive_into_store, sized, specs

from viac_bench.core import registry
from viac_bench.results.store import contents_without_timings
from viac_bench.run.plan import RunOptions

PENDULUM = registry.get_task("classic/Pendulum-v1")
AGENTS = (sized("td3", 16), sized("sac", 16) + "+expectile", sized("td3", 16) + "+bon:n=4")


@pytest.mark.slow
@pytest.mark.parametrize("batched", [1, 2], ids=["alone", "two-seeds-batched"])
def test_a_run_key_run_twice_stores_identical_numbers(tmp_path: Path, batched: int) -> None:
    grid = specs([PENDULUM], AGENTS, seeds=(0, 1), budget=TINY)
    stores = []
    for attempt in ("first", "again"):
        folder = tmp_path / attempt
        folder.mkdir()
        options = RunOptions(checkpoint_dir=folder / "ckpt", torch_threads=1, vectorize_seeds=batched)
        summary, runs, evals, integrity = drive_into_store(folder, grid, workers=2, options=options)
        assert summary.ok and len(summary.completed) == len(grid) and integrity == "ok"
        assert all(e["updates"] > 0 for e in evals if e["step"] == TINY.steps)  # they learned
        stores.append(contents_without_timings(folder / "r.db"))
    first, again = stores
    assert [r["key"] for r in first["runs"]] == [r["key"] for r in again["runs"]]
    for table in ("evaluations", "train_metrics"):
        assert first[table] == again[table], table
    # the runs' rows too, but for the attempt's provenance (the same machine and commit: it is equal too)
    assert first["runs"] == again["runs"]
