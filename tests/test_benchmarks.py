"""The speed benchmark runs end to end (tiny budgets: it proves the script works, it measures nothing)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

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
