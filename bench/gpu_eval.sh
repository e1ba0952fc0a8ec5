#!/usr/bin/env bash
# Holdout evaluation of a GPU run: bench/gpu_eval.sh NAME HOLDOUT... (100 episodes each, warp, 100 worlds).
set -uo pipefail
NAME=$1; shift
OUT=${OUT:-/tmp/out}; RUN=/tmp/runs/$NAME; DEST=$OUT/$NAME
mkdir -p "$DEST"
export MUJOCO_GL=disable
for h in "$@"; do
  python -m asp eval --checkpoint "$RUN" --holdout "$h" --episodes 100 --num-envs 100 --backend warp 2>&1 \
    | grep -v "^Module\|^Warp\|^   " >> "$DEST/eval.txt"
done
cat "$DEST/eval.txt"
