#!/usr/bin/env bash
# Issue 11 (session 32): one card, one call: `asp bench --selfplay` of the asp package in OLD_TREE (.gpu/old: git
# archive REV asp | tar -x -C .gpu/old) and of this tree's, with asp.fuse on and off (ASP_FUSE=0), then
# bench/selfplay_calls.py on this tree. Each row a fresh process; rows.txt has each row's exit code and end time.
#   ENVS (4096,16384), ROW_S (170: seconds a row may take; a fused row's first compiles add about a minute)
set -uo pipefail
source bench/gpu_host.sh
ENVS=${ENVS:-4096,16384}
row() {  # row NAME TREE ENVS [VAR=VALUE...]: the self-play bench of TREE's asp package
  local name=$1 tree; tree=$(cd "$2" && pwd); local envs=$3; shift 3
  (cd "$tree" && env "$@" PYTHONPATH="$tree:/tmp/site" MUJOCO_GL=disable timeout "${ROW_S:-170}" python -m asp bench \
    --selfplay --backend warp --num-objects 1 --steps 16 --updates 3 --num-envs "$envs") 2>&1 | grep -v "^Module" \
    > "$OUT/$name.txt"
  echo "$name rc=${PIPESTATUS[0]} $(date -u +%T)" >> "$OUT/rows.txt"
}
row nofuse . 4096 ASP_FUSE=0
row old "${OLD_TREE:-.gpu/old}" "$ENVS"
row fused . "$ENVS"
PYTHONPATH="$PWD:/tmp/site" MUJOCO_GL=disable timeout 90 python bench/selfplay_calls.py --num-envs 4096 2>&1 \
  | grep -v "^Module" > "$OUT/selfplay_calls.txt"
echo "calls rc=${PIPESTATUS[0]} $(date -u +%T)" >> "$OUT/rows.txt"
