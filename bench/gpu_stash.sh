#!/usr/bin/env bash
# A device call's carried run parts (DIR/NAME/ckpt.partNN, config.json, metrics.jsonl, checkpoint.sha256; DIR is
# .gpu/run unless given, or one of bench/gpu_carry.sh's .gpu/runK) kept in $CARRIED (/tmp/carried_run), so that
# parts carried by several calls (64 MiB each) add up on the machine for bench/gpu_join.sh to join: run it as (or
# before) each call that carries some.
set -euo pipefail
DIR=${1:-.gpu/run}
CARRIED=${CARRIED:-/tmp/carried_run}
mkdir -p "$CARRIED"
cp -r "$DIR/." "$CARRIED/"
ls "$CARRIED"/*
