#!/usr/bin/env bash
# A device call carries the working tree and its parts within 64 MiB; the shipped checkpoints under docs/results
# (~30 MB) leave no room for a 47 MB engine part. bench/gpu_aside.sh out [KEEP...] moves every tracked file over
# 100 kB (ASIDE_BYTES) but the KEEP paths into .gpu/aside (ignored, so it stays here); bench/gpu_aside.sh back returns them.
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
ASIDE=.gpu/aside
case "${1:-}" in
  out)
    shift
    git ls-files -z | while IFS= read -r -d '' f; do
      [ -f "$f" ] && [ "$(stat -c %s "$f")" -gt "${ASIDE_BYTES:-100000}" ] || continue
      for k in "$@"; do [ "$f" = "$k" ] && continue 2; done
      mkdir -p "$ASIDE/$(dirname "$f")" && mv "$f" "$ASIDE/$f" && echo "aside: $f"
    done
    ;;
  back)
    [ -d "$ASIDE" ] || exit 0
    (cd "$ASIDE" && find . -type f -print0) | while IFS= read -r -d '' f; do
      mkdir -p "$(dirname "$f")" && mv "$ASIDE/$f" "$f"
    done
    rm -rf "$ASIDE"
    git status --short
    ;;
  *) echo "usage: bench/gpu_aside.sh out [KEEP...] | back" >&2; exit 2 ;;
esac
