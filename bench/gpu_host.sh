#!/usr/bin/env bash
# Sourced by the device calls' scripts (bench/gpu_session.sh, bench/gpu_meshes.sh) at their start, in the tree's root:
# 1. A kernel cache: a fresh machine loads MuJoCo Warp's kernels instead of compiling them. CACHE_DIR names its folder
#    of parts (bench/gpu_cache.sh save DIR): .gpu/cache where an earlier call's came back and was carried, else the
#    committed bench/warpcache (session 27's: an H100, warp 1.19.0, the engine's kernels and the mesh CCD ones, 43-52 s
#    each to compile; keep it with bench/gpu_aside.sh out ... bench/warpcache/warpcache.part00). Session 26's fresh
#    H200 spent about 250 s compiling before and in its first update.
# 2. $OUT/gpu.txt: the card, and the host's CPU too. An Adam step is bound by the host (session 18's profile), and
#    session 20's were a fifth slower than session 19's on the same card model and code path, with nothing logged to
#    tell the two hosts apart. Whether numba came (the mujoco backend's compiled controller needs it).
CACHE_DIR=${CACHE_DIR:-$([ -d .gpu/cache ] && echo .gpu/cache || echo bench/warpcache)}
if [ -d "$CACHE_DIR" ] && [ ! -d "$HOME/.cache/warp" ]; then bash bench/gpu_cache.sh load "$CACHE_DIR"; fi
{ nvidia-smi --query-gpu=name,memory.total --format=csv,noheader; grep -m1 "model name" /proc/cpuinfo; nproc
  python -c "import numba; print('numba', numba.__version__)" 2>/dev/null || echo "numba missing"; } > "$OUT/gpu.txt"
