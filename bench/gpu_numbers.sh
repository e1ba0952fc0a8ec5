#!/usr/bin/env bash
# One device call for the GPU numbers of issues 11-14 (no training): bench/gpu_numbers.sh
# CUDA-only tests, the self-play bench at 4096 and 16384 worlds, the mujoco backend on the host's cores (MJ=1),
# warp with 8 random meshes at 4096 and 16384 worlds (MESH=1) and 1/4/10 meshes at 4096 (MESH_SCALE=1; the convex parts come
# from $ASP_CACHE when staged there), and the hybrid policy's self-play bench (VISION=0 skips it); each step has
# its own time limit and writes $OUT/<step>.txt.
# Carried caches, where present: .gpu/cache (warp's kernels, bench/gpu_cache.sh) and .gpu/asp_cache (the meshes'
# convex parts, made on the dev box by any mesh run: coacd takes about 20 s for the 8 of the mesh bench).
set -uo pipefail
export MUJOCO_GL=disable
if [ -d .gpu/cache ] && [ ! -d "$HOME/.cache/warp" ]; then bash bench/gpu_cache.sh load .gpu/cache; fi
if [ -d .gpu/asp_cache ]; then export ASP_CACHE=$PWD/.gpu/asp_cache; fi
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader > "$OUT/gpu.txt"
timeout 100 python -m pytest -q -rs tests/backends/test_warp.py tests/learn/test_no_sync.py -k cuda > "$OUT/tests_cuda.txt" 2>&1
timeout 160 python -m asp bench --selfplay --backend warp --num-objects 1 --num-envs 4096,16384 --steps 32 --updates 3 \
  > "$OUT/bench_selfplay.txt" 2>&1
if [ -n "${MJ:-}" ]; then
  timeout 60 python -m asp bench --backend mujoco --num-envs 1024 --threads 1,16 --steps 10 > "$OUT/bench_mujoco.txt" 2>&1
fi
if [ -n "${MESH:-}" ]; then
  timeout 150 python -m asp bench --backend warp --objects meshes --num-objects 8 --num-envs 4096,16384 --steps 20 \
    > "$OUT/bench_mesh8.txt" 2>&1
fi
if [ -n "${MESH_SCALE:-}" ]; then
  for k in 1 4 10; do
    timeout 60 python -m asp bench --backend warp --objects meshes --num-objects $k --num-envs 4096 --steps 20 \
      > "$OUT/bench_mesh$k.txt" 2>&1
  done
fi
if [ "${VISION:-1}" = 1 ]; then
  # the hybrid policy's role buffers at 4096 worlds and 64x64 take ~80 GB (docs/results.md): half on an H100
  MIB=$(nvidia-smi --query-gpu=memory.total --format=csv,noheader,nounits | head -1)
  VISION_ENVS=$([ "${MIB:-0}" -gt 100000 ] && echo 4096 || echo 2048)
  timeout 150 python -m asp bench --selfplay --backend warp --num-objects 1 --num-envs "$VISION_ENVS" --steps 32 \
    --updates 2 --vision --vision-size 64 > "$OUT/bench_vision.txt" 2>&1
fi
nvidia-smi --query-gpu=name --format=csv,noheader >> "$OUT/gpu.txt"
