#!/usr/bin/env bash
# The reference boards in the making, one `viac-bench run` each, in order. Resumable and idempotent: rerun
# this script to go on (completed runs are skipped, interrupted ones resume from their checkpoints).
# Run from the repository root after scripts/setup.sh; niced, so other work on the machine goes first.
set -uo pipefail
cd "$(dirname "$0")/../.."
export MUJOCO_GL=egl
V=.venv/bin/viac-bench
HERE=leaderboard/in-progress
# The suites' default comparison (td3, td3+expectile, td3+bon:n=64, sac, sac+expectile), 5 seeds batched per
# (task, agent) in one process, 2 workers x 1 torch thread (this machine's 2 cores).
COMMON="--seeds 5 --vectorize-seeds 5 --workers 2 --torch-threads 1"
run() { echo "=== $(date -Is) $*"; nice -n 19 $V run "$@"; echo "=== $(date -Is) exit $?"; }
# multiagent: complete, published in leaderboard/multiagent-quick/ (its README section has the commands).
# sparse, HER future:k=4 (the suite's default): FetchReach at 10k env steps (its quick 5k leaves every agent
# under 50% success) and PointMaze_UMaze at 30k. FetchPush is not here: at 50k its best FetchReach agent
# (td3+expectile) stayed at 0% success at every evaluation (README.md), and a budget where it could pass 50%
# does not fit the plan.
run --suite sparse --tasks FetchReach --preset quick --steps 10000 --eval-every 1000 $COMMON --store $HERE/sparse/results.db
run --suite sparse --tasks PointMaze_UMaze --preset quick --steps 30000 --eval-every 2500 $COMMON --store $HERE/sparse/results.db
# dmc-easy, the two DMC tasks and metaworld are not here: their ETAs (README.md) do not fit the plan.
