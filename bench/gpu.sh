#!/usr/bin/env bash
# The H100 benchmarks of docs/benchmarks.md: warp stepping vs the engine alone, cameras, and mujoco on the same machine.
set -uo pipefail
OUT=${OUT:-/tmp/bench_out}
mkdir -p "$OUT"
# The H100 machine has no EGL/OSMesa: mujoco is imported with GL off (warp ray-traces its own images).
export MUJOCO_GL=disable
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt" 2>&1
python -m asp bench --backend warp --num-envs 1024,4096,16384 --steps 50 2>&1 | tee "$OUT/warp_steps.md"
python -m asp bench --backend warp --num-envs 4096 --steps 10 --no-raw --cameras front,wrist,goal \
  --image-sizes 64,128 --render-steps 10 2>&1 | tee "$OUT/warp_cameras.md"
python -m asp bench --backend mujoco --num-envs 16,256,1024 --steps 10 2>&1 | tee "$OUT/mujoco_steps.md"
