#!/usr/bin/env bash
# A run's checkpoint that came back in parts (CKPT_BACK=1 and bench/gpu_pack.sh, over one or two calls) laid out for
# the next session: bench/gpu_carry.sh RUN DIR... takes RUN's parts (RUN-ckpt.partNN) and, from each DIR's rest.tgz,
# RUN/config.json, metrics.jsonl and checkpoint.sha256 (a later DIR's win), checks the joined parts against the
# digest, and spreads them over .gpu/run1/RUN, .gpu/run2/RUN, ... of at most CARRY_MIB (48) each, so that each fits
# a call beside the working tree. It prints the calls that take them to the machine; then bench/gpu_session.sh
# with RUN_TAG set as before resumes RUN exactly. ../shared/gpu/stage begins with rm -rf .gpu: stage the engine parts
# first, then run this (the DIRs under /work/.device outlive it).
set -euo pipefail
RUN=$1; shift
WORK=$(mktemp -d); trap 'rm -rf "$WORK"' EXIT
for d in "$@"; do
  for f in "$d/$RUN"-ckpt.part*; do [ -f "$f" ] && cp "$f" "$WORK/${f##*/$RUN-}"; done
  if [ -f "$d/rest.tgz" ]; then
    tar -xzf "$d/rest.tgz" -C "$WORK" --wildcards "./$RUN/config.json" "./$RUN/metrics.jsonl" "./$RUN/checkpoint.sha256" 2>/dev/null || true
  fi
done
for f in config.json metrics.jsonl checkpoint.sha256; do
  [ -f "$WORK/$RUN/$f" ] || { echo "no $RUN/$f in the rest.tgz of $*" >&2; exit 2; }
done
ls "$WORK"/ckpt.part* > /dev/null 2>&1 || { echo "no $RUN-ckpt.part* in $*" >&2; exit 2; }
want=$(cut -d' ' -f1 "$WORK/$RUN/checkpoint.sha256")
have=$(cat "$WORK"/ckpt.part* | sha256sum | cut -d' ' -f1)
[ "$want" = "$have" ] || { echo "the parts of $RUN do not join to its checkpoint (a part missing or damaged)" >&2; exit 3; }
rm -rf .gpu/run[0-9]*
limit=$(( ${CARRY_MIB:-48} * 1024 * 1024 ))
k=1; used=0
mkdir -p ".gpu/run$k/$RUN" && cp "$WORK/$RUN"/* ".gpu/run$k/$RUN/"
for f in "$WORK"/ckpt.part*; do
  size=$(stat -c %s "$f")
  if [ "$used" -gt 0 ] && [ $((used + size)) -gt "$limit" ]; then k=$((k + 1)); used=0; mkdir -p ".gpu/run$k/$RUN"; fi
  cp "$f" ".gpu/run$k/$RUN/"; used=$((used + size))
done
echo "the checkpoint of $RUN joins ($want); carry it in with these device calls, one after another, on one machine:"
for i in $(seq 1 "$k"); do echo "  carry [\".gpu/run$i\"], command: bash bench/gpu_stash.sh .gpu/run$i"; done
