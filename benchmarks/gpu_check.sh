#!/usr/bin/env bash
# The speed issue's device check, prepared to run in one call of the device tool (about 5 minutes there,
# ROUNDS=1):
# our agents on CUDA against Stable-Baselines3 on the same GPU, through benchmarks/throughput.py.
#
# Here, once:   bash benchmarks/gpu_wheels.sh      (wheels for the device's Python into .whl/, git-ignored)
# There:        the device tool's run with carry [".whl"] and the command
#               bash benchmarks/gpu_check.sh
#               (a timeout_s of 480 leaves time for a second try within the 15 minutes)
# Try it here:  PYVER=3.11 bash benchmarks/gpu_wheels.sh && OUT=/tmp/gpu DEVICE=cpu STEPS=1300 \
#               bash benchmarks/gpu_check.sh   (in an environment without the env stack, to prove the wheels)
#
# First a smoke check of everything the measurement touches (both tasks step, SB3 learns 20 steps, one td3
# update on $DEVICE), on the device's own numpy; if it fails, again with the pinned numpy 2.3.5 carried in
# .whl/numpy/ (the device had numpy 2.5, which the env stack's pins never met).
#
# Writes $OUT/gpu_check.log: the machine (nvidia-smi, torch, CPU count) and throughput.py's tables and
# SUMMARY line for one seed (td3, sac) on HalfCheetah-v5 and dmc cheetah-run, 8 seeds batched (fp32 and
# bf16) and the operator costs, ours on $DEVICE, SB3 on its own automatic device (CUDA when present).
set -uo pipefail
cd "$(dirname "$0")/.."
OUT="${OUT:?set OUT: the folder the log goes to (the device tool sets it)}"
DEVICE="${DEVICE:-cuda}"
STEPS="${STEPS:-3000}"
ROUNDS="${ROUNDS:-1}"
SITE="${SITE:-/tmp/site}"
mkdir -p "$OUT"
LOG="$OUT/gpu_check.log"

install() {
  python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target "$SITE" "$@"
}
install .whl/*.whl || exit 1
export PYTHONPATH="$SITE" MUJOCO_GL=egl PYTHONUNBUFFERED=1

# Everything the measurement touches, once and quickly: both tasks step, SB3 learns, one td3 update on
# $DEVICE.
smoke() {
  python3 - "$DEVICE" <<'PY'
import sys
import numpy as np
import torch
import stable_baselines3
from viac_bench.core import agentspec, registry
from viac_bench.testing import random_batch
sys.path.insert(0, "benchmarks")
from throughput import TASKS  # the tasks the measurement runs
print("python", sys.version.split()[0], "torch", torch.__version__, "cuda", torch.cuda.is_available(),
      torch.cuda.get_device_name(0) if torch.cuda.is_available() else "", "numpy", np.__version__,
      "sb3", stable_baselines3.__version__)
print("tasks:", len(registry.task_index()[0]))
for task_id in TASKS:
    env = registry.get_task(task_id).make(0)
    env.reset(seed=0)
    for _ in range(20):
        env.step(env.action_space.sample())
    stable_baselines3.TD3("MlpPolicy", env, learning_starts=10, seed=0).learn(20)
agent = agentspec.parse("td3").build(17, 6, 0, sys.argv[1])
print("td3 update on", sys.argv[1], agent.update(random_batch(17, 6, 256, torch.Generator().manual_seed(0))))
print("smoke ok")
PY
}

{
  echo "gpu_check: $(date -u +%FT%TZ) commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown)"
  echo "device $DEVICE, steps $STEPS, rounds $ROUNDS, cpus $(nproc)"
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv 2>&1 || true
  if ! smoke; then
    echo "smoke check failed on this machine's numpy: again with the pinned one, $(ls .whl/numpy)"
    install .whl/numpy/*.whl && smoke
  fi
} 2>&1 | tee "$LOG"
if ! grep -q "^smoke ok" "$LOG"; then
  echo "gpu_check: the smoke check failed twice, nothing measured" | tee -a "$LOG"
  exit 1
fi

# One invocation, every measurement: the single-seed runs are the longest (2 algos x 2 tasks x 2 libraries
# x ROUNDS spawned processes). --threads 2 as on the 2-core CPU, so the CPU side of each run stays alike.
python3 benchmarks/throughput.py --device "$DEVICE" --steps "$STEPS" --rounds "$ROUNDS" --threads 2 \
  --only single,batched,cost 2>&1 | tee -a "$LOG"
