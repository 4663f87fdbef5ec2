#!/usr/bin/env bash
# The speed issue's device check, prepared to run in one call of the device tool (about 5 minutes there, ROUNDS=1):
# our agents on CUDA against Stable-Baselines3 on the same GPU, through benchmarks/throughput.py.
#
# Here, once:   bash benchmarks/gpu_wheels.sh      (wheels for the device's Python into .whl/, git-ignored)
# There:        the device tool's run with carry [".whl"] and the command
#               bash benchmarks/gpu_check.sh
#               (a timeout_s of 480 leaves time for a second try within the 15 minutes)
# Try it here:  PYVER=3.11 bash benchmarks/gpu_wheels.sh && OUT=/tmp/gpu DEVICE=cpu STEPS=1300 \
#               bash benchmarks/gpu_check.sh   (in an environment without the env stack, to prove the wheels)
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

python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target "$SITE" \
  .whl/*.whl || exit 1
export PYTHONPATH="$SITE" MUJOCO_GL=egl PYTHONUNBUFFERED=1

{
  echo "gpu_check: $(date -u +%FT%TZ) commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown)"
  echo "device $DEVICE, steps $STEPS, rounds $ROUNDS, cpus $(nproc)"
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv 2>&1 || true
  python3 -c "import sys, torch, numpy; print('python', sys.version.split()[0], 'torch', torch.__version__,
'cuda', torch.cuda.is_available(), torch.cuda.get_device_name(0) if torch.cuda.is_available() else '',
'numpy', numpy.__version__)"
  python3 -c "import viac_bench_agents, viac_bench_tasks, stable_baselines3, dm_control, shimmy
from viac_bench import registry
print('imports ok; tasks:', len(registry.task_index()[0]))"
} 2>&1 | tee "$LOG"

# One invocation, every measurement: the single-seed runs are the longest (2 algos x 2 tasks x 2 libraries
# x ROUNDS spawned processes). --threads 2 as on the 2-core CPU, so the CPU side of each run stays alike.
python3 benchmarks/throughput.py --device "$DEVICE" --steps "$STEPS" --rounds "$ROUNDS" --threads 2 \
  --only single,batched,cost 2>&1 | tee -a "$LOG"
