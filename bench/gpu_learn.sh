#!/usr/bin/env bash
# Issue 10's H100 learning runs: bench/gpu_learn.sh NAME TIME_LIMIT_S [train overrides...]
# Trains preset blocks1 on warp for TIME_LIMIT_S (resuming .gpu/run/NAME when it holds a checkpoint; a new run
# starts from INIT's weights where set: an export of an earlier session's run made with --with-alice),
# then leaves metrics.jsonl, config.json, train.log and Bob's and Alice's exported weights (bob-uUPDATE.pt) under $OUT/NAME
# (at most 8 files come back from a call, so the report's PNGs stay in the run directory). The full checkpoint stays in
# /tmp/runs; with CKPT_BACK=1 it also comes back in parts (bench/gpu_pack.sh).
set -uo pipefail
NAME=$1; LIMIT=$2; shift 2
OUT=${OUT:-/tmp/out}; RUN=/tmp/runs/$NAME; DEST=$OUT/$NAME
mkdir -p "$DEST" /tmp/runs
export MUJOCO_GL=disable
if [ -f ".gpu/run/$NAME/checkpoint.pt" ] && [ ! -d "$RUN" ]; then cp -r ".gpu/run/$NAME" "$RUN"; fi
# A checkpoint brought back in parts by an earlier session (CKPT_BACK=1 below), carried in over several calls:
# joined and checked; a part missing or damaged stops the call, so that a continuation never starts over silently.
if [ ! -d "$RUN" ]; then bash bench/gpu_join.sh "$NAME" "$RUN" || exit 4; fi
if [ -d "$RUN" ] && [ ! -f "$RUN/checkpoint.pt" ]; then  # a run killed before its first checkpoint: start over
  mv "$RUN" "$RUN.killed.$(date +%s)"
fi
if [ -f "$RUN/checkpoint.pt" ]; then
  # RESUME_ARGS: what a resume may change (asp/learn/checkpoint.py's RESUME_OPTIONS), e.g. "--game.bob-steps-per-object
  # 200" to go on with the paper's turns after blocks1's 50 (session 17's lever), kept by later resumes.
  python -m asp train --resume "$RUN" --time-limit "$LIMIT" --no-progress ${RESUME_ARGS:-} 2>&1 \
    | grep -v "^Module\|^Warp\|^   " > "$DEST/train.log"
else
  python -m asp train --backend warp --preset blocks1 --run-dir "$RUN" --time-limit "$LIMIT" --no-progress \
    ${INIT:+--init-from "$INIT"} "$@" \
    2>&1 | grep -v "^Module\|^Warp\|^   " > "$DEST/train.log"
fi
python -m asp report "$RUN" --out "$RUN/report" > /dev/null 2>&1
UPDATE=$(tail -1 "$RUN/metrics.jsonl" | python -c 'import json, sys; print(json.load(sys.stdin)["update"])')
# With Alice (11.5 MB) the file can start the next session's run (asp train --init-from); older snapshots lack the flag.
python -m asp export --checkpoint "$RUN" --out "$DEST/bob-u$UPDATE.pt" --with-alice \
  || python -m asp export --checkpoint "$RUN" --out "$DEST/bob-u$UPDATE.pt"
cp "$RUN/metrics.jsonl" "$RUN/config.json" "$DEST/"
# CKPT_BACK=1: the whole checkpoint in parts of 15 MiB (a file that comes back holds 16 MiB at most), with its
# digest, so that the next session resumes this run exactly instead of restarting Adam and the pool (--init-from).
if [ -n "${CKPT_BACK:-}" ]; then bash bench/gpu_split.sh "$RUN" "$DEST"; fi
tail -3 "$DEST/train.log"
