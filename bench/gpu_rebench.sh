#!/usr/bin/env bash
# Re-run of the stepping benchmarks (raw mujoco_warp rate from the same states; mujoco with the scalar PID loop).
set -uo pipefail
OUT=${OUT:-/tmp/bench_out}; mkdir -p "$OUT"
export MUJOCO_GL=disable
python -m asp bench --backend warp --num-envs 1024,4096,16384 --steps 50 2>&1 | grep -v "^Module\|^Warp\|^   " | tee "$OUT/warp_steps.md"
python -m asp bench --backend mujoco --num-envs 16,256,1024 --steps 10 2>&1 | tee "$OUT/mujoco_steps.md"
