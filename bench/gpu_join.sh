#!/usr/bin/env bash
# bench/gpu_join.sh NAME RUN: the checkpoint parts of run NAME that bench/gpu_stash.sh kept in $CARRIED
# (/tmp/carried_run) joined into the run directory RUN and checked against their digest (exit 4 and no RUN when they
# do not join); nothing to do when none were carried.
set -uo pipefail
NAME=$1; RUN=$2
PARTS=${CARRIED:-/tmp/carried_run}/$NAME
[ -f "$PARTS/checkpoint.sha256" ] || exit 0
mkdir -p "$RUN" && cat "$PARTS"/ckpt.part* > "$RUN/checkpoint.pt" && cp "$PARTS/config.json" "$PARTS/metrics.jsonl" "$RUN/"
(cd "$RUN" && sha256sum -c "$PARTS/checkpoint.sha256") || { echo "checkpoint parts of $NAME do not join" >&2; rm -rf "$RUN"; exit 4; }
