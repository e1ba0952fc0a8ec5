#!/usr/bin/env bash
# One H100 training run for docs/results.md: bench/gpu_train.sh NAME TIME_LIMIT_S [train overrides...]
# Trains preset blocks1 on warp, evaluates push-1, flip and pick-and-place (100 episodes each), measures the
# backend's own rate on the same settings, and leaves metrics, evals and plots under $OUT/NAME.
set -uo pipefail
NAME=$1; LIMIT=$2; shift 2
OUT=${OUT:-/tmp/out}; RUN=/tmp/runs/$NAME; DEST=$OUT/$NAME
mkdir -p "$DEST"
export MUJOCO_GL=disable
python -m asp bench --backend warp --num-envs 4096 --num-objects 1 --steps 30 --no-raw > "$DEST/backend_rate.md" 2>&1
python -m asp train --backend warp --preset blocks1 --run-dir "$RUN" --time-limit "$LIMIT" --eval-every 25 \
  --no-progress "$@" > "$DEST/train.log" 2>&1
for h in push-1 flip pick-and-place; do
  python -m asp eval --checkpoint "$RUN" --holdout $h --episodes 100 --num-envs 100 --backend warp 2>&1 | grep -v "^Module\|^Warp\|^ " >> "$DEST/eval.txt"
done
python -m asp report "$RUN" --out "$DEST/report" > /dev/null 2>&1
cp "$RUN/metrics.jsonl" "$RUN/config.json" "$DEST/"
tail -3 "$DEST/train.log"; cat "$DEST/backend_rate.md" | tail -3; cat "$DEST/eval.txt"
