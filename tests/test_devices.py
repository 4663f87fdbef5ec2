"""Device choice: `auto` resolves to what this machine has, a bad or absent device is a one-line error
naming the valid choices, agents build on the device they are given, and an algorithm that does not
declare `supports_device` is refused anything but the CPU."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import cli

from viac_bench.contracts import Batch, UsageError
from viac_bench.core import agentspec
from viac_bench.run import devices
from viac_bench.testing import random_batch

HAS_CUDA = torch.cuda.is_available()


def test_auto_picks_cuda_only_when_torch_sees_it():
    assert devices.resolve(None) == devices.resolve("auto") == ("cuda" if HAS_CUDA else "cpu")
    assert devices.resolve("cpu") == "cpu"


@pytest.mark.parametrize("bad", ["gpu", "cuda:x", "CPU", ""])
def test_a_misspelled_device_names_the_choices(bad: str):
    with pytest.raises(UsageError, match=r"valid: auto, cpu, cuda, cuda:N"):
        devices.check(bad)


@pytest.mark.skipif(HAS_CUDA, reason="needs a machine without CUDA")
def test_cuda_on_a_machine_without_it_says_what_there_is():
    with pytest.raises(
        UsageError, match=r"device='cuda:1': this machine has 0 CUDA device\(s\); valid here: auto, cpu"
    ):
        devices.resolve("cuda:1")


@pytest.mark.slow
def test_the_cli_refuses_an_absent_device_before_running(tmp_path):
    bad = "cuda:7" if not HAS_CUDA else "cuda:99"
    proc = cli(
        "run", "--suite", "classic", "--preset", "smoke", "--store", str(tmp_path / "r.db"), "--device", bad
    )
    assert proc.returncode == 2
    assert f"device='{bad}'" in proc.stderr and "valid here: auto, cpu" in proc.stderr
    assert not (tmp_path / "r.db").exists()  # nothing ran, nothing stored


@pytest.mark.parametrize("algo", ["td3", "sac"])
def test_agents_live_on_the_device_they_are_built_for(algo: str):
    device = devices.resolve("auto")
    agent = agentspec.parse(f"{algo}:hidden=16x16").build(3, 2, [0, 1], device)
    assert agent.device == torch.device(device)
    assert all(p.device.type == torch.device(device).type for p in agent.critic.parameters())
    batch = random_batch(3, 2, 8, torch.Generator().manual_seed(0))  # host memory: the agent moves it
    stacked = Batch(**{k: torch.stack([v, v]) for k, v in vars(batch).items()})
    metrics = agent.update(stacked)
    assert np.isfinite(metrics["critic_loss"]).all()
    action = agent.act(np.zeros((2, 3), np.float32), explore=True)  # numpy in, numpy out, on any device
    assert isinstance(action, np.ndarray) and action.shape == (2, 2)


def test_the_cpu_agent_is_the_one_built_without_a_device():
    """Passing device='cpu' changes nothing: the same weights and the same noise as before devices existed."""
    a = agentspec.parse("td3:hidden=16x16").build(3, 2, 0)
    b = agentspec.parse("td3:hidden=16x16").build(3, 2, 0, "cpu")
    obs = np.ones(3, np.float32)
    assert np.array_equal(a.act(obs, explore=True), b.act(obs, explore=True))


def test_an_algorithm_without_device_support_is_refused_a_gpu():
    pytest.importorskip("viac_bench_example")  # examples/plugin-agent, installed by scripts/setup.sh
    spec = agentspec.parse("ddpg")
    assert not spec.supports_device and agentspec.parse("td3").supports_device
    with pytest.raises(UsageError, match=r"'ddpg' trains on the CPU only.*valid: cpu"):
        spec.build(3, 2, 0, "cuda")
    spec.build(3, 2, 0, "cpu")  # the CPU is always fine
