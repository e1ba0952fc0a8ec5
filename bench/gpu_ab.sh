#!/usr/bin/env bash
# Issue 11: one card, one call: `asp bench --selfplay` of the asp package in OLD_TREE (.gpu/old: git archive REV asp |
# tar -x -C .gpu/old) and of this tree's, then bench/selfplay_calls.py and the warp backend's CUDA tests on this tree.
# Each row a fresh process; rows.txt has each row's exit code and end time. Session 32's first call ran this script's
# first version (f00a881), with a row for asp.fuse, reverted since.
#   ENVS (4096,16384), ROW_S (170: seconds a row may take), TEST_S (100; 0: no tests)
set -uo pipefail
source bench/gpu_host.sh
ENVS=${ENVS:-4096,16384}
row() {  # row NAME TREE: the self-play bench of TREE's asp package
  local name=$1 tree; tree=$(cd "$2" && pwd)
  (cd "$tree" && PYTHONPATH="$tree:/tmp/site" MUJOCO_GL=disable timeout "${ROW_S:-170}" python -m asp bench --selfplay \
    --backend warp --num-objects 1 --steps 16 --updates 3 --num-envs "$ENVS") 2>&1 | grep -v "^Module" > "$OUT/$name.txt"
  echo "$name rc=${PIPESTATUS[0]} $(date -u +%T)" >> "$OUT/rows.txt"
}
row old "${OLD_TREE:-.gpu/old}"
row new .
export PYTHONPATH="$PWD:/tmp/site" MUJOCO_GL=disable
timeout 90 python bench/selfplay_calls.py --num-envs 4096 2>&1 | grep -v "^Module" > "$OUT/selfplay_calls.txt"
echo "calls rc=${PIPESTATUS[0]} $(date -u +%T)" >> "$OUT/rows.txt"
if [ "${TEST_S:-100}" -gt 0 ]; then
  PYTHONUNBUFFERED=1 timeout "${TEST_S:-100}" python -m pytest -v -rs tests/backends/test_warp.py -k cuda \
    2>&1 | grep -v "^Module" > "$OUT/tests_cuda.txt"
  echo "tests rc=${PIPESTATUS[0]} $(date -u +%T)" >> "$OUT/rows.txt"
fi
