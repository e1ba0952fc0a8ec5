#!/usr/bin/env bash
# One device call for issues 10 and 11: bench/gpu_session.sh LIMIT_S
# Stage the engine parts with `../shared/gpu/stage` (4 parts): warp's training keeps the torch controller on the GPU
# and needs no numba. MJ_BENCH's CPU controller does: session 26's H200 image had numba 0.68.0 (gpu.txt tells);
# where one lacks it, `../shared/gpu/stage numba` (6 parts) brings it, or that step runs interpreted (a warning).
#   TEST_S: seconds for the CUDA-only tests first (0: skip); BENCH_S: seconds for the self-play bench
#   (0: skip) at BENCH_ENVS worlds (4096,16384; 16-step rollouts as the presets); TAIL_S: seconds kept for the runs' final evaluation and export (170); MJ_BENCH=1: the mujoco backend on 1 and 16 threads; CALLS=1: bench/selfplay_calls.py at 4096 worlds; PROFILE=1: bench/update_profile.py at 16384; OVERLAP=1: bench/overlap_bench.py at 16384 (on OVERLAP_AGENTS, default INIT); SOLO=1: the ABC run alone; SNAP=old: train from the old snapshot; TRAIN_ARGS: overrides for new runs (e.g. --eval-every 0);
#   B_NAME, B_ARGS: the second run's name and its own overrides (noabc, --no-abc; e.g. bob200 and
#   "--game.bob-steps-per-object 200" to set 200-step turns against blocks1's 50 from the same INIT).
# Trains blocks1 with ABC and a second run (default: without ABC), concurrently on the one GPU (the same budget for both), from the
# source snapshot .gpu/src/$SNAP.tar (a later call on the same machine resumes both runs from /tmp/runs);
# if a new run dies within its first 150 s it falls back to .gpu/src/old.tar (the last snapshot that
# ran on a GPU) for the time left. Each run's results land in $OUT/<run>-<snapshot>-<RUN_TAG>.
# A hybrid's agents (19.6 MB at 64x64) are over what a file that comes back holds (16 MiB): where a file is, the
# script ends with bench/gpu_bundle.sh --if-large, which sends all of $OUT back as parts of one tar ($TAG.tar.partN).
# Calls that carry an engine part (.gpu/pN) fit in 64 MiB only with the shipped checkpoints set aside: before them
# bench/gpu_aside.sh out [the INIT file to keep, e.g. docs/results/h100-2026-12-22-s17/agents-u132.pt], after them back.
# CKPT_BACK=1: each run's whole checkpoint also comes back in parts (bench/gpu_learn.sh; bench/gpu_pack.sh SRC after
# this script, and again in a call of its own for the parts past 64 MiB); the next session lays them out with
# bench/gpu_carry.sh RUN DIR... and carries them in over the calls it prints (bench/gpu_stash.sh), and the run
# resumes exactly.
set -uo pipefail
LIMIT=$1; T0=$SECONDS; SNAP=${SNAP:-new}
# The runs' names end in RUN_TAG (default the UTC date): asp report joins evaluations to the run of their name, and
# every session's run was abc-new before (two sessions' runs of one shape took each other's evaluations).
TAG=${RUN_TAG:-$(date -u +%Y%m%d)}
# Without .gpu/src/new.tar the new snapshot is the working tree that came with the call (so that the last part of the
# engine packages fits in the same call); without old.tar there is no fallback.
for v in new old; do
  if [ -f ".gpu/src/$v.tar" ]; then mkdir -p "/tmp/src_$v" && tar -xf ".gpu/src/$v.tar" -C "/tmp/src_$v"
  elif [ "$v" = new ]; then rm -rf /tmp/src_new && ln -s "$PWD" /tmp/src_new; fi
done
# pybullet_data's meshes, where bench/gpu_meshdata.sh's .gpu/pbd came with the call (the machine has no pybullet)
PBD=$([ -d .gpu/pbd ] && echo "$PWD/.gpu/pbd" || true)
new_src() {  # new_src SECONDS CMD...: CMD in the new snapshot, on its own modules, for at most SECONDS
  local limit=$1; shift
  ( cd /tmp/src_new && PYTHONPATH="/tmp/src_new:/tmp/site${PBD:+:$PBD}" MUJOCO_GL=disable timeout "$limit" "$@" )
}
source bench/gpu_host.sh  # the kernel cache loaded, $OUT/gpu.txt written
if [ -d .gpu/run ]; then bash bench/gpu_stash.sh > /dev/null; fi
# The card's clocks, power and temperature every 15 s: session 18's run slowed by a third at one update, collection
# and learner together, with nothing logged to tell whether the card did.
nvidia-smi --query-gpu=timestamp,clocks.sm,clocks.mem,power.draw,temperature.gpu,utilization.gpu \
  --format=csv -l 15 > "$OUT/gpu_clocks.csv" 2>&1 &
CLOCKS=$!
if [ "${TEST_S:-0}" -gt 0 ]; then
  # warp's tests last: on a machine with no kernel cache their compile would leave the others no time; each test's
  # name and outcome unbuffered, so that a timeout still shows which ran (session 21's file came back empty)
  PYTHONUNBUFFERED=1 new_src "$TEST_S" python -m pytest -v -rs tests/learn/test_async_update.py tests/learn/test_distributed.py tests/learn/test_no_sync.py tests/backends/test_warp.py -k cuda \
    > "$OUT/tests_cuda.txt" 2>&1
fi
if [ "${BENCH_S:-100}" -gt 0 ]; then
  new_src "$BENCH_S" python -m asp bench --selfplay --backend warp --num-objects 1 \
    --num-envs "${BENCH_ENVS:-4096,16384}" --steps 16 --updates 3 > "$OUT/bench_selfplay.txt" 2>&1
fi
if [ -n "${CALLS:-}" ]; then  # issue 11: each backend call of a game step, timed alone, and the top kernels
  new_src 240 python bench/selfplay_calls.py --num-envs 4096 2>&1 | grep -v "^Module" > "$OUT/selfplay_calls.txt"
fi
if [ -n "${PROFILE:-}" ]; then  # issue 11: where a 16,384-world update's time and device waits go
  new_src 180 python bench/update_profile.py --backend warp --device cuda --num-envs 16384 --minibatch-steps 16384 \
    ${INIT:+--agents "$INIT"} 2>&1 | grep -v "^Module\|^USDT" > "$OUT/update_profile.txt"
fi
if [ -n "${OVERLAP:-}" ]; then  # issue 11: does the update run beside the collection? (bench/overlap_bench.py)
  # OVERLAP_AGENTS (default INIT): trained agents, so that Bob's update with its ABC demos is in what it times
  agents=${OVERLAP_AGENTS:-${INIT:-}}
  new_src 240 python bench/overlap_bench.py --backend warp --device cuda --num-envs 16384 \
    ${agents:+--agents "$agents"} 2>&1 | grep -v "^Module" > "$OUT/overlap.txt"
fi
# ASYNC_AUTO=1: new runs take --async-update when its CUDA test passed above and the overlap bench measured the update
# at least OVERLAP_MIN (1.05: session 21 measured 1.12x in training on an H200) faster beside the collection; the choice and its reasons go to $OUT/async.txt.
if [ -n "${ASYNC_AUTO:-}" ]; then
  gain=$(grep -o "update) / both: [0-9.]*" "$OUT/overlap.txt" 2>/dev/null | grep -o "[0-9.]*$")
  tested=$(grep "test_async_update.py::" "$OUT/tests_cuda.txt" 2>/dev/null | grep -c "PASSED")
  if [ -n "$gain" ] && awk -v g="$gain" -v m="${OVERLAP_MIN:-1.05}" 'BEGIN { exit !(g >= m) }' && [ "${tested:-0}" -gt 0 ] \
     && ! grep "test_async_update.py::" "$OUT/tests_cuda.txt" | grep -q "FAILED\|ERROR"; then
    TRAIN_ARGS="${TRAIN_ARGS:-} --async-update"
  fi
  echo "overlap ${gain:-none}, async CUDA tests passed ${tested:-0}: TRAIN_ARGS=${TRAIN_ARGS:-}" > "$OUT/async.txt"
fi
if [ -n "${MJ_BENCH:-}" ]; then  # issue 12: the mujoco backend on this host's 16 cores
  new_src 90 python -m asp bench --backend mujoco --num-envs 1024 --threads 1,16 --steps 10 > "$OUT/bench_mujoco.txt" 2>&1
fi
# After its time limit a run still evaluates, reports and exports: about 160 s at blocks1's 100 episodes of three
# holdouts with two runs on one H100 (2026-12-21), so TAIL_S is kept back for it.
LIMIT=$((LIMIT - (SECONDS - T0) - ${TAIL_S:-170}))
pair() {  # pair SNAPSHOT LIMIT: start both runs, wait for both
  ( cd "/tmp/src_$1" && PYTHONPATH="/tmp/src_$1:/tmp/site" bash bench/gpu_learn.sh "abc-$1-$TAG" "$2" ${TRAIN_ARGS:-} ) > "$OUT/abc-$1.txt" 2>&1 &
  local a=$!
  if [ -n "${SOLO:-}" ]; then wait $a; return; fi
  local b_name=${B_NAME:-noabc}
  ( cd "/tmp/src_$1" && PYTHONPATH="/tmp/src_$1:/tmp/site" bash bench/gpu_learn.sh "$b_name-$1-$TAG" "$2" ${B_ARGS---no-abc} ${TRAIN_ARGS:-} ) > "$OUT/$b_name-$1.txt" 2>&1 &
  local b=$!
  wait $a $b
}
pair "$SNAP" "$LIMIT"
if [ "$SNAP" = new ] && [ -d /tmp/src_old ] && ! ls "$OUT"/abc-new-"$TAG"/bob-u*.pt > /dev/null 2>&1 && [ $((SECONDS - T0)) -lt 150 ]; then
  echo "new snapshot died early; falling back to the old one" | tee "$OUT/fallback.txt"
  pair old $((LIMIT - (SECONDS - T0) - 20))
fi
nvidia-smi --query-gpu=name --format=csv,noheader >> "$OUT/gpu.txt"
kill $CLOCKS 2>/dev/null
bash bench/gpu_bundle.sh --if-large "$TAG"
