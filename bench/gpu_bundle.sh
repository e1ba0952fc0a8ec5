#!/usr/bin/env bash
# What a device call sends back is 8 files of 16 MiB at most, and a hybrid's agents alone are 19.6 MB at 64x64.
# bench/gpu_bundle.sh [--if-large] NAME: everything under $OUT packed into one tar, split into $OUT/NAME.tar.partN
# of PART_MIB (15) each. Here, `cat DIR/NAME.tar.part* | tar -x -C DEST` lays it out again. Exits 3 where the parts
# are more than OUT_FILES (8): then less must go into one call.
# --if-large: only where a file under $OUT is over LARGE_MIB (16, what one file that comes back holds); else $OUT
# stays as it is (bench/gpu_session.sh ends so).
set -euo pipefail
if [ "${1:-}" = --if-large ]; then
  shift
  [ -n "$(find "$OUT" -type f -size +"$(( ${LARGE_MIB:-16} * 1024 ))"k -print -quit)" ] || exit 0
fi
NAME=$1
STAGE=$(mktemp -d)
shopt -s dotglob nullglob
mv "$OUT"/* "$STAGE"/
tar -C "$STAGE" -cf - . | split -b "${PART_MIB:-15}M" -d -a 1 - "$OUT/$NAME.tar.part"
rm -rf "$STAGE"
parts=("$OUT/$NAME".tar.part*)
ls -la "$OUT"
if [ "${#parts[@]}" -gt "${OUT_FILES:-8}" ]; then
  echo "${#parts[@]} parts: more than the ${OUT_FILES:-8} files a call sends back" >&2
  exit 3
fi
