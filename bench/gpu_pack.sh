#!/usr/bin/env bash
# What comes back from a device call: 8 files of 16 MiB each, 64 MiB together. bench/gpu_pack.sh SRC copies Bob's
# exports, then each run's checkpoint parts (CKPT_BACK=1 in bench/gpu_learn.sh), into $OUT one by one, named
# RUN-FILE, while the files stay under 7 and the bytes under 64 MiB less REST_MIB (2) kept for $OUT/rest.tgz, which
# packs everything else under SRC. What it sent is listed in SRC/.sent: on a warm machine, a further call of
# bench/gpu_pack.sh SRC (a fresh $OUT) sends what is left (an 81 MiB checkpoint needs two calls). OUT_MIB and
# OUT_FILES (64, 8) are the device's limits; tests/test_transport.py sets them smaller.
set -euo pipefail
SRC=$1
shopt -s nullglob
SENT=$SRC/.sent
touch "$SENT"
budget=$(( (${OUT_MIB:-64} - ${REST_MIB:-2}) * 1024 * 1024 - $(du -cb "$OUT" | tail -1 | cut -f1) ))
count=$(find "$OUT" -maxdepth 1 -type f | wc -l)
left=0
for f in "$SRC"/*/bob-u*.pt "$SRC"/*/ckpt.part*; do
  grep -qxF "$f" "$SENT" && continue
  size=$(stat -c %s "$f")
  if [ "$count" -ge $(( ${OUT_FILES:-8} - 1 )) ] || [ "$size" -gt "$budget" ]; then echo "left on the machine: $f" >&2; left=1; continue; fi
  cp "$f" "$OUT/$(basename "$(dirname "$f")")-$(basename "$f")"
  echo "$f" >> "$SENT"
  budget=$((budget - size)); count=$((count + 1))
done
tar -czf "$OUT/rest.tgz" -C "$SRC" --exclude='bob-u*.pt' --exclude='ckpt.part*' --exclude=.sent .
[ "$left" = 0 ] || echo "files left: run bench/gpu_pack.sh $SRC again in a call of its own" >&2
ls -la "$OUT"
