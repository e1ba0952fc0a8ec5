#!/usr/bin/env bash
# One device call for the GPU rows left of issues 12 and 13: bench/gpu_meshes.sh LIMIT_S
# Needs the engine parts staged with numba (`../shared/gpu/stage numba`: the mujoco row's compiled controller) and
# .gpu/pbd (bench/gpu_meshdata.sh: pybullet_data's meshes, which the machine lacks) carried in. Each step has its own
# time limit, so a slow compile costs its own row only; every file lands in $OUT as it is written.
#   1. issue 12: the mujoco backend at 1024 worlds on 1 and 16 threads (the 16-core host's 12x target);
#   2. issue 13: warp with 8 random meshes at 4096 and 16,384 worlds, then 10 at 4096 (the fall from 1 to 10);
#   3. issue 13: faults and buffer overflows by kind in a 1,000-step random rollout of 8 meshes at 4096 worlds;
#   4. warp's kernel cache into $OUT/cache (bench/gpu_cache.sh), so a later session's machine loads, not compiles.
# A fresh machine first loads a kernel cache (bench/gpu_host.sh). MJ_BENCH=0 skips step 1, MESH10=0 the 10-mesh row;
# MESH_SWEEP=1 adds 1, 4, 8 and 10 meshes at 4096 worlds on one card (the fall from 1 to 10 under one contact rule).
set -uo pipefail
LIMIT=${1:-560}; T0=$SECONDS
export PYTHONPATH="$PWD:/tmp/site:$PWD/.gpu/pbd" MUJOCO_GL=disable PYTHONUNBUFFERED=1
left() { echo $((LIMIT - (SECONDS - T0) - 25)); }  # what is left, less the cache's save
step() {  # step SECONDS FILE CMD...: CMD for at most SECONDS (and what is left), its output and time into $OUT/FILE
  local s=$1 f=$2; shift 2
  [ "$(left)" -lt "$s" ] && s=$(left)
  [ "$s" -gt 10 ] || { echo "no time left" > "$OUT/$f"; return; }
  local t=$SECONDS
  timeout "$s" "$@" > "$OUT/$f" 2>&1
  echo "rc $? after $((SECONDS - t)) s of $s" >> "$OUT/$f"
}
source bench/gpu_host.sh > "$OUT/cache_load.txt" 2>&1  # the kernel cache loaded, $OUT/gpu.txt written
[ "${MJ_BENCH:-1}" = 0 ] || step 100 bench_mujoco.txt python -m asp bench --backend mujoco --num-envs 1024 --threads 1,16 --steps 10
step 200 mesh8.txt python -m asp bench --backend warp --objects meshes --num-objects 8 --num-envs 4096,16384 --steps 50
step 150 fault8.txt python bench/fault_count.py warp 4096 1000 --meshes 8 --device cuda
[ "${MESH_SWEEP:-0}" = 0 ] || step 300 sweep.txt bash -c 'for k in 1 4 8 10; do
  python -m asp bench --backend warp --objects meshes --num-objects $k --num-envs 4096 --steps 50 | grep "^| warp"; done'
[ "${MESH10:-1}" = 0 ] || step 150 mesh10.txt python -m asp bench --backend warp --objects meshes --num-objects 10 --num-envs 4096 --steps 50
bash bench/gpu_cache.sh save "$OUT/cache" > "$OUT/cache.txt" 2>&1
