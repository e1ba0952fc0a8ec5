#!/usr/bin/env bash
# Issue 14's hybrid rates and issue 11's state rates in one device call, on one card: bench/gpu_hybrid.sh
# After the engine parts (../shared/gpu/stage); carry bench/warpcache (bench/gpu_aside.sh out
# bench/warpcache/warpcache.part00). Each row is `asp bench --selfplay` at 64x64 with the CNN in bf16 (session 26's
# fastest), under its own limit, into $OUT/<row>.txt; $OUT/rows.txt logs each row's exit code and end time. The hybrid
# rows time UPDATES (8) updates after one: random players' 50-step turns must end for an update to hold them (session
# 26's 2 updates held few, and timed 14-15 k env steps/s against a run's 8.7 k).
#   VARIANTS: the rows, each NAME=FLAGS, | for a space (default: the CNN in one epoch of three, session 30's fastest
#   on an H100, first as a warm-up and again; then with smaller encoders; then plain).
#   A NAME starting old_ runs the asp package of OLD_TREE (.gpu/old: e.g. git archive REV asp | tar -x -C .gpu/old),
#   for an A/B on one card. ROW_S: seconds a row (150). ENVS: worlds (4096; 2048 where 4096 ran out of memory on this card).
#   STATE_S: seconds for the state bench at 4096 and 16,384 worlds (0: skip; default 150 on an H100, else 0).
#   CNN_S: seconds for bench/cnn_forward.py --compile (0: skip). BACKEND: warp (mujoco tries the script on a CPU).
set -uo pipefail
export MUJOCO_GL=${MUJOCO_GL:-disable}
source bench/gpu_host.sh
ENVS=${ENVS:-4096}
row() {  # row NAME LIMIT CMD...
  local name=$1 limit=$2; shift 2
  timeout "$limit" "$@" 2>&1 | grep -v "^Module\|^Warp\|^   " > "$OUT/$name.txt"
  echo "$name rc ${PIPESTATUS[0]} at ${SECONDS}s" >> "$OUT/rows.txt"
}
BENCH=(python -m asp bench --selfplay --backend "${BACKEND:-warp}" --num-objects 1 --steps 16)
VARIANTS=${VARIANTS:-"warm_e1=--vision-epochs|1 e1=--vision-epochs|1 e1_c16=--vision-epochs|1|--vision-channels|16,16,16 e1_c8=--vision-epochs|1|--vision-channels|8,16,16 plain="}
hybrid() {  # hybrid NAME FLAGS: one hybrid row; a NAME starting old_ runs the asp package of OLD_TREE (.gpu/old)
  local tree=$PWD
  case $1 in old_*) tree=$(cd "${OLD_TREE:-.gpu/old}" && pwd) ;; esac
  (cd "$tree" && PYTHONPATH="$tree:${PYTHONPATH:-}" row "hybrid_$1" "${ROW_S:-150}" "${BENCH[@]}" --vision \
    --vision-bf16 --num-envs "$ENVS" --updates "${UPDATES:-8}" ${2//|/ } && python -c "import asp; print(asp.__file__)" \
    >> "$OUT/hybrid_$1.txt")
}
for v in $VARIANTS; do
  hybrid "${v%%=*}" "${v#*=}"
  # torch's OutOfMemoryError or warp's "out of memory" (its graph launch): the rest at 2048 worlds
  if grep -qi "out of memory" "$OUT/hybrid_${v%%=*}.txt" && [ "$ENVS" -gt 2048 ]; then ENVS=2048; hybrid "${v%%=*}" "${v#*=}"; fi
done
# issue 11 asks for the H100's table: by default the state rows run on an H100 only
STATE_S=${STATE_S:-$(nvidia-smi --query-gpu=name --format=csv,noheader 2>/dev/null | grep -q H100 && echo 150 || echo 0)}
if [ "$STATE_S" -gt 0 ]; then row state "$STATE_S" "${BENCH[@]}" --num-envs 4096,16384 --updates 3; fi
if [ "${CNN_S:-60}" -gt 0 ]; then row cnn_forward "${CNN_S:-60}" python bench/cnn_forward.py --compile; fi
nvidia-smi --query-gpu=name,memory.used,memory.total --format=csv,noheader >> "$OUT/gpu.txt"
