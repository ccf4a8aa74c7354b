#!/usr/bin/env bash
# The reduced ExORL experiments of RESULTS.md in one device call: both experiments on the
# machine's CPU cores 2.. (ndarray backend, tiny networks) while the GPU runs the dynamics
# experiment for a few methods on the CUDA backend (or times learning steps), pinned to cores
# 0-1. Expects the stripped `fpmem` built with `--features cuda,mujoco` in $BIN (bins.tar.xz)
# and the MuJoCo setup (.mujoco/, carried). Writes $OUT/log.txt,
# $OUT/{dynamics,environment,dynamics-cuda}.{txt,err} (or $OUT/bench_update.jsonl) and the run
# directories' text files as $OUT/runs.tar.gz (checkpoints and datasets left out).
source "$(dirname "$0")/setup.sh"
export CUBECL_AUTOTUNE_LEVEL=${CUBECL_AUTOTUNE_LEVEL:-minimal}
N=$(nproc)
printf '[dmc]\nsuite_dir = "%s"\n' "$PWD/.mujoco/dm_control/suite" > "$OUT/exorl.toml"
SEEDS=${SEEDS:-0,1}
COMMON="--seeds $SEEDS --preset reduced --steps ${STEPS:-1500} --eval-every ${EVAL_EVERY:-500} \
  --rollouts ${ROLLOUTS:-5} --episodes ${EPISODES:-50} --explorer random --config $OUT/exorl.toml"
T=${EXPERIMENT_TIMEOUT:-540}
log "machine: $(nvidia-smi --query-gpu=name --format=csv,noheader), $N cores, cwd $PWD"
log "dynamics (walker-occluded) and environment experiments on cores 2-$((N - 1)): $COMMON"
( timeout "$T" taskset -c 2-$((N - 1)) "$BIN/fpmem" experiment dynamics --domains walker-occluded \
    $COMMON --jobs ${DYN_JOBS:-8} --out runs/dynamics > "$OUT/dynamics.txt" 2> "$OUT/dynamics.err";
  echo "rc=$?" >> "$OUT/dynamics.txt" ) &
( timeout "$T" taskset -c 2-$((N - 1)) "$BIN/fpmem" experiment environment \
    $COMMON --jobs ${ENV_JOBS:-6} --out runs/environment > "$OUT/environment.txt" 2> "$OUT/environment.err";
  echo "rc=$?" >> "$OUT/environment.txt" ) &
# The GPU meanwhile (cores 0-1): GPU_PART=experiment runs the dynamics experiment for
# GPU_METHODS on the CUDA backend (same scale, seed 0); GPU_PART=bench times learning steps.
if [ "${GPU_PART:-experiment}" = experiment ]; then
  log "dynamics experiment on CUDA (${GPU_METHODS:-fb-gru,fb-stack,td3-gru}, seed 0, cores 0-1)"
  timeout "$T" taskset -c 0,1 "$BIN/fpmem" experiment dynamics --domains walker-occluded \
      ${COMMON/--seeds $SEEDS/--seeds 0} --methods "${GPU_METHODS:-fb-gru,fb-stack,td3-gru}" \
      --jobs 3 --backend cuda --out runs/dynamics-cuda > "$OUT/dynamics-cuda.txt" 2> "$OUT/dynamics-cuda.err"
  echo "rc=$?" >> "$OUT/dynamics-cuda.txt"
else
  for c in ${CASES:-"fb-gru:32"}; do
    m=${c%%:*}; w=${c##*:}
    log "bench update $m L=$w (cores 0-1)"
    timeout "${UPDATE_TIMEOUT:-400}" taskset -c 0,1 "$BIN/fpmem" bench update --backend cuda --agent "$m" \
        --window "$w" --warmup 2 --steps 10 >> "$OUT/bench_update.jsonl" 2>> "$OUT/bench_update.err" \
        || echo "$m L=$w rc=$?" >> "$OUT/bench_update.err"
  done
fi
log "waiting for the experiments"
wait
tar czf "$OUT/runs.tar.gz" --exclude='checkpoint*' --exclude='*.npz' --exclude='*.mpk' runs 2>/dev/null
log "done"
