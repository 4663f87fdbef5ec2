"""viac_bench.run.allocator: after `tune()` a best-of-n update stops page-faulting its activations, and the
opt-out holds. Each probe is a fresh interpreter: mallopt settings are process-wide."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from viac_bench.run import allocator

# Minor page faults per td3+bon:n=16 update (its [2, 16 x 256, 256] activations are freed and reallocated
# every update), after three warm-up updates; and what tune() said. The untouched probe calls tune() only
# after measuring, under the opt-out, and prints what that call said as well.
PROBE = """
import resource, sys, torch
from viac_bench.core import agentspec
from viac_bench.run import allocator
from viac_bench.contracts import Batch
status = allocator.tune() if sys.argv[1] == "tune" else "untouched"
torch.set_num_threads(1)
agent = agentspec.parse("td3+bon:n=16").build(17, 6, 0)
g = torch.Generator().manual_seed(0)
B = 256
batch = Batch(torch.randn(B, 17, generator=g), torch.rand(B, 6, generator=g) * 2 - 1,
              torch.randn(B, generator=g), torch.randn(B, 17, generator=g), torch.zeros(B), torch.zeros(B))
for _ in range(3):
    agent.update(batch)
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(10):
    agent.update(batch)
faults = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 10
print(status, faults, allocator.tune() if sys.argv[1] == "untouched" else "-")
"""

glibc = pytest.mark.skipif(allocator._libc() is None, reason="mallopt is glibc's")


def _probe(mode: str, **env: str) -> tuple[str, float, str]:
    full = {k: v for k, v in os.environ.items() if k != allocator.ENV_VAR} | env
    out = subprocess.run([sys.executable, "-c", PROBE, mode], env=full, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    status, faults, later = out.stdout.split()
    return status, float(faults), later


@pytest.fixture(scope="module")
def probes() -> dict[str, tuple[str, float, str]]:
    """The two probes: untouched (then tune() under the opt-out), and tuned before measuring."""
    return {
        "untouched": _probe("untouched", **{allocator.ENV_VAR: "default"}),
        "tune": _probe("tune"),
    }


@glibc
@pytest.mark.slow
def test_tune_stops_the_page_faults_of_a_best_of_n_update(probes: dict[str, tuple[str, float, str]]):
    (status, untouched, _), (tuned_status, tuned, _) = probes["untouched"], probes["tune"]
    assert (status, tuned_status) == ("untouched", "tuned")
    # measured here: about 2,200 faults per update with glibc's defaults, about 130 tuned
    assert tuned < untouched / 4, (untouched, tuned)


@glibc
@pytest.mark.slow
def test_opt_out_leaves_glibc_alone(probes: dict[str, tuple[str, float, str]]):
    assert probes["untouched"][2] == "default"


def test_a_bad_choice_names_the_valid_ones():
    out = subprocess.run(
        [sys.executable, "-c", "from viac_bench.run import allocator; allocator.tune()"],
        env=os.environ | {allocator.ENV_VAR: "fast"},
        capture_output=True,
        text=True,
    )
    assert out.returncode != 0
    assert "VIAC_BENCH_MALLOC='fast'" in out.stderr and "tuned, default" in out.stderr
