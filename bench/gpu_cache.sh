#!/usr/bin/env bash
# Warp's kernel cache across device sessions: a fresh GPU machine compiles MuJoCo Warp's kernels first (44 s for
# one contact kernel, the first training update 67 s on an H100, 2026-12-21), the cache makes that a load.
#   bench/gpu_cache.sh save DIR   the cache as DIR/warpcache.partNN, 15 MiB each (a call brings back 8 files of 16)
#   bench/gpu_cache.sh load DIR   unpack DIR/warpcache.part* into ~/.cache (a mismatched warp or card recompiles)
# ../shared/gpu/stage begins with rm -rf .gpu, .gpu/cache with it: copy a saved cache there after staging.
set -euo pipefail
CACHE=${WARP_CACHE_ROOT:-$HOME/.cache}
case "${1:-}" in
  save)
    mkdir -p "$2"
    tar -C "$CACHE" -czf - warp | split -b 15M -d - "$2/warpcache.part"
    n=$(ls "$2"/warpcache.part* | wc -l)
    [ "$n" -le 7 ] || { echo "cache is $n parts: more than one call brings back"; exit 2; }
    echo "saved $(du -sh "$CACHE/warp" | cut -f1) of kernels in $n parts under $2" ;;
  load)
    ls "$2"/warpcache.part* > /dev/null 2>&1 || { echo "no warpcache.part* under $2"; exit 2; }
    mkdir -p "$CACHE"
    cat "$2"/warpcache.part* | tar -C "$CACHE" -xzf -
    echo "loaded $(du -sh "$CACHE/warp" | cut -f1) of kernels into $CACHE/warp" ;;
  *) echo "usage: bench/gpu_cache.sh save|load DIR"; exit 2 ;;
esac
