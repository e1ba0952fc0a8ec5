#!/usr/bin/env bash
# What comes back from a device call (8 files of 16 MiB at most): bench/gpu_pack.sh SRC copies each run's checkpoint
# parts (CKPT_BACK=1 in bench/gpu_learn.sh), then Bob's exports, into $OUT one by one, named RUN-FILE, while fewer
# than 7 are there, and packs everything else under SRC into $OUT/rest.tgz (the eighth); what does not fit is named.
set -euo pipefail
SRC=$1
shopt -s nullglob
files=("$SRC"/*/ckpt.part*)
exports=("$SRC"/*/bob-u*.pt)
for f in "${files[@]}" "${exports[@]}"; do
  [ "$(find "$OUT" -maxdepth 1 -type f | wc -l)" -lt 7 ] || { echo "left on the machine: $f" >&2; continue; }
  cp "$f" "$OUT/$(basename "$(dirname "$f")")-$(basename "$f")"
done
tar -czf "$OUT/rest.tgz" -C "$SRC" --exclude='bob-u*.pt' --exclude='ckpt.part*' .
ls -la "$OUT"
