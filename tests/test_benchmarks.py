"""The speed benchmark runs end to end (tiny budgets: it proves the script works, it measures nothing)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]


def test_throughput_script_runs_every_measurement_and_prints_its_summary():
    pytest.importorskip("stable_baselines3")
    cmd = [
        sys.executable,
        str(ROOT / "benchmarks" / "throughput.py"),
        *("--steps", "1100", "--learning-starts", "1000", "--rounds", "1", "--reps", "3", "--seeds", "2"),
        *("--tasks", "classic/Pendulum-v1", "--capacity", "2000", "--threads", "1"),
    ]
    proc = subprocess.run(
        cmd, capture_output=True, text=True, timeout=600, env=os.environ | {"MUJOCO_GL": "egl"}
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = proc.stdout.strip().splitlines()[-1]
    keys = ["single_td3", "single_sac", "batched2_td3", "bon64_cost", "pg1_cost", "batched2_td3_fp32"]
    values = dict(kv.split("=") for kv in summary.removeprefix("SUMMARY ").split())
    assert list(values) == keys, summary
    assert all(re.fullmatch(r"\d+\.\d\d", v) and float(v) > 0 for v in values.values()), summary
    assert "RSS growth after filling" in proc.stdout


def test_update_fingerprints_repeat_and_see_a_one_ulp_change(monkeypatch: pytest.MonkeyPatch):
    """benchmarks/update_hash.py is the check that a speed change kept the numbers bitwise: it must give the
    same fingerprint twice, and another one when a single weight moves by one ulp."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import update_hash
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    first = update_hash.fingerprint("td3", [0, 1], updates=3)
    assert update_hash.fingerprint("td3", [0, 1], updates=3) == first
    from viac_bench_agents import td3

    build = td3.TD3.__init__

    def nudged(self, *args, **kwargs):
        build(self, *args, **kwargs)
        w = self.critic.net.weights[0]
        with torch.no_grad():
            w.view(-1)[0] = torch.nextafter(w.view(-1)[0], torch.tensor(1.0))

    monkeypatch.setattr(td3.TD3, "__init__", nudged)
    assert update_hash.fingerprint("td3", [0, 1], updates=3) != first


def test_time_to_leaderboard_plans_each_setting_as_the_runner_does():
    cmd = [
        sys.executable,
        str(ROOT / "benchmarks" / "time_to_leaderboard.py"),
        *("--suite", "classic", "--preset", "quick", "--tasks", "Pendulum", "--steps", "1200"),
        *("--agents", "td3", "td3+bon:n=4", "--seeds", "3", "--repeats", "1", "--workers", "2"),
    ]
    proc = subprocess.run(
        cmd, capture_output=True, text=True, timeout=600, env=os.environ | {"OMP_WAIT_POLICY": "PASSIVE"}
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = {
        line.split()[0]: line.split()
        for line in proc.stdout.splitlines()
        if line.split() and line.split()[0] in ("default", "unbatched", "default-bf16", "unbatched-bf16")
    }
    assert list(rows) == ["default", "unbatched", "default-bf16", "unbatched-bf16"], proc.stdout
    # auto: two (task, agent) buckets of 3 seeds for 2 workers, so each bucket is one job of S=3
    assert rows["default"][1:3] == ["2", "3"] and rows["unbatched"][1:3] == ["6", "1"], proc.stdout
    assert all(float(r[-3]) > 0 for r in rows.values()), proc.stdout  # the ETA in hours, before the spread
    assert re.search(r"classic/Pendulum-v1: [\d,]+ env steps/s on one core", proc.stdout), proc.stdout


def _script(name: str, *args: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, str(ROOT / "benchmarks" / name), *args]
    return subprocess.run(
        cmd, capture_output=True, text=True, timeout=900, env=os.environ | {"MUJOCO_GL": "egl"}
    )


TD7_SMALL = "td7:zs_dim=16,encoder_hidden=16,critic_hidden=16,actor_hidden=16,batch_size=32"


def test_td7_speed_script_times_td7_beside_td3():
    """Pendulum's 200-step episodes: td7's updates at its episode ends (400, 600) fall inside the window."""
    proc = _script(
        "td7_speed.py",
        *("--steps", "600", "--learning-starts", "200", "--rounds", "1", "--tasks", "classic/Pendulum-v1"),
        *("--agents", "td3:hidden=16x16,batch_size=32", TD7_SMALL),
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = [line for line in proc.stdout.splitlines() if line.strip().startswith("classic/Pendulum-v1")]
    assert len(rows) == 2 and rows[0].rstrip().endswith("1.00x"), proc.stdout
    assert re.search(r"td7:\S+\s+\d+\.\d steps/s\s+\d+\.\d\dx", rows[1]), rows[1]


def test_td7_learning_script_runs_into_a_store_and_reports(tmp_path: Path):
    store = str(tmp_path / "r.db")
    proc = _script(
        "td7_learning.py",
        "run",
        *("--suite", "classic", "--task", "Pendulum", "--steps", "600", "--eval-every", "300"),
        *("--eval-episodes", "1", "--seeds", "1", "--learning-starts", "200", "--workers", "1"),
        *("--agents", TD7_SMALL, "td3:hidden=16x16,batch_size=32", "--store", store),
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    table = [
        line for line in proc.stdout.splitlines() if line.startswith("| 300 |") or line.startswith("| 600 |")
    ]
    assert len(table) == 2 and all("(n=1)" in line for line in table), proc.stdout
    assert "evaluated checkpoint" in proc.stdout and "0/0" in proc.stdout  # step 300: the initial networks
