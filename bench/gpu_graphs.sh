#!/usr/bin/env bash
# Issue 11: the Adam steps as CUDA graphs (--ppo.cuda-graphs) on one card, part by part in one call; rows.txt has
# each part's exit code and end time, each part a fresh process.
#   PARTS (tests,update,plain,graphs,async,old,compile): the CUDA tests of the graphs, the update's sync and the async update;
#   bench/update_bench.py plain and graphed, with and without demos; `asp bench --selfplay` of this tree plain, with
#   --cuda-graphs, with --cuda-graphs --async-update, and of OLD_TREE's asp package (git archive REV asp | tar -x -C
#   .gpu/old); compile: bench/compile_overhead.py on the card (session 32's compiled game step, 3x slower there).
#   ENVS (4096,16384), UPDATES (6: timed updates a row), WARMUP (3: untimed updates first, --warmup-updates; not
#   given to OLD_TREE, whose bench has one), ROW_S (170: seconds a bench row may take), TEST_S (150), TESTS (the
#   three files' CUDA tests)
set -uo pipefail
source bench/gpu_host.sh
export MUJOCO_GL=disable PYTHONUNBUFFERED=1
ENVS=${ENVS:-4096,16384}
log() { echo "$1 rc=$2 $(date -u +%T)" >> "$OUT/rows.txt"; }
selfplay() {  # selfplay NAME TREE [ARGS...]: the self-play bench of TREE's asp package
  local name=$1 tree; tree=$(cd "$2" && pwd); shift 2
  (cd "$tree" && PYTHONPATH="$tree:/tmp/site" timeout "${ROW_S:-170}" python -m asp bench --selfplay --backend warp \
    --num-objects 1 --steps 16 --updates "${UPDATES:-6}" --num-envs "$ENVS" "$@") 2>&1 | grep -v "^Module" > "$OUT/$name.txt"
  log "$name" "${PIPESTATUS[0]}"
}
export PYTHONPATH="$PWD:/tmp/site"
for part in ${PARTS//,/ }; do
  case $part in
    tests)
      timeout "${TEST_S:-150}" python -m pytest -v -rs ${TESTS:-tests/learn/test_cuda_graphs.py \
        tests/learn/test_no_sync.py tests/learn/test_async_update.py} -k "cuda or graph" 2>&1 | grep -v "^Module" > "$OUT/tests.txt"
      log tests "${PIPESTATUS[0]}" ;;
    update)
      for demos in 2048 0; do
        for graphs in "" --cuda-graphs; do
          timeout 90 python bench/update_bench.py --device cuda --columns 16384 --minibatch-columns 1024 \
            --demos "$demos" --updates 3 $graphs 2>&1 | grep -v "^Module" >> "$OUT/update_bench.txt"
          log "update demos=$demos $graphs" "${PIPESTATUS[0]}"
        done
      done ;;
    plain) selfplay plain . --warmup-updates "${WARMUP:-3}" ;;
    graphs) selfplay graphs . --warmup-updates "${WARMUP:-3}" --cuda-graphs ;;
    async) selfplay graphs_async . --warmup-updates "${WARMUP:-3}" --cuda-graphs --async-update ;;
    old) selfplay old "${OLD_TREE:-.gpu/old}" ;;
    compile)
      timeout 240 python bench/compile_overhead.py --device cuda --num-envs 4096 2>&1 | grep -v "^Module" \
        > "$OUT/compile_overhead.txt"
      log compile "${PIPESTATUS[0]}" ;;
    *) echo "unknown part $part" >> "$OUT/rows.txt" ;;
  esac
done
