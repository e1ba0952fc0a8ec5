#!/usr/bin/env bash
# bench/gpu_split.sh RUN DEST: RUN/checkpoint.pt as DEST/ckpt.partNN of PART_MIB (15; a file that comes back from a
# device call holds 16 MiB at most) with its digest DEST/checkpoint.sha256, for bench/gpu_pack.sh to send back.
set -euo pipefail
split -b "${PART_MIB:-15}M" -d -a 2 "$1/checkpoint.pt" "$2/ckpt.part"
(cd "$1" && sha256sum checkpoint.pt) > "$2/checkpoint.sha256"
