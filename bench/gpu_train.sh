#!/usr/bin/env bash
# One H100 training run for docs/results.md: bench/gpu_train.sh NAME TIME_LIMIT_S [train overrides...]
# Measures the backend's own rate on the training settings (once), trains preset blocks1 on warp for
# TIME_LIMIT_S of wall-clock, and leaves the log, metrics and plots under $OUT/NAME (the run stays in /tmp/runs).
set -uo pipefail
NAME=$1; LIMIT=$2; shift 2
OUT=${OUT:-/tmp/out}; RUN=/tmp/runs/$NAME; DEST=$OUT/$NAME
mkdir -p "$DEST" /tmp/runs
export MUJOCO_GL=disable
[ -f /tmp/runs/backend_rate.md ] || python -m asp bench --backend warp --num-envs 4096 --num-objects 1 --steps 30 \
  --no-raw 2>&1 | grep -v "^Module\|^Warp\|^ " > /tmp/runs/backend_rate.md
cp /tmp/runs/backend_rate.md "$DEST/"
python -m asp train --backend warp --preset blocks1 --run-dir "$RUN" --time-limit "$LIMIT" --eval-every 25 \
  --no-progress "$@" 2>&1 | grep -v "^Module\|^Warp\|^   " > "$DEST/train.log"
python -m asp report "$RUN" --out "$DEST/report" > /dev/null 2>&1
cp "$RUN/metrics.jsonl" "$RUN/config.json" "$DEST/"
tail -4 "$DEST/train.log"; tail -3 "$DEST/backend_rate.md"
