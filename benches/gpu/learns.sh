#!/usr/bin/env bash
# Does FB-GRU learn as well on CUDA as on ndarray? (The CUDA-speed issue's "training on CUDA still
# learns"; RESULTS.md's GPU walker run and the CartPole checks of BENCHMARKS.md had the CUDA FB-GRU
# runs lower.) The reduced POPGym experiment on StatelessCartPoleHard, FB-GRU, seeds $SEEDS
# (default 0–7), side by side on one machine: ndarray on cores $NDCORES (default 4..; all its
# runs at once, $NJOBS in parallel), and on cores $CUDACORES (default 0–3) four CUDA variants
# one after another — the default, `FPMEM_MATMUL=cublas` (cuBLAS products), `FPMEM_TF32=off` (every product of the update in full
# f32: the GRU's hidden-side products, the `Pre`/`Head` layers and the FB losses' `F Bᵀ`,
# forward and backward; see `src/matmul/mod.rs`) and `FPMEM_GRU_KERNEL=generic` (Burn's ops for the GRU loop in place of
# the fused kernels) — each with its runs one at a time ($CJOBS, default 1: on 2026-12-15 six
# runs in one process sharing the GPU made ≈ 61 learning steps per second in all, where one at a
# time had made ≈ 210 on 2026-12-14). Everything stops at $SECS seconds (default 170); the run
# directories come back as $OUT/learns.tgz (checkpoints excluded), `fpmem report` makes the
# tables.
source "$(dirname "$0")/setup.sh"
SEEDS=${SEEDS:-0,1,2,3,4,5,6,7}
N=$(nproc)
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader > "$OUT/machine.txt" 2>&1
exp() { # exp DIR BACKEND JOBS [ENV...]
  local dir=$1 backend=$2 jobs=$3; shift 3
  env "$@" "$BIN/fpmem" experiment popgym --preset reduced --steps "${STEPS:-2000}" \
      --envs StatelessCartPoleHard --methods fb-gru --seeds "$SEEDS" --episodes 500 \
      --jobs "$jobs" --backend "$backend" --out "$OUT/learns/$dir" > "$OUT/learns-$dir.log" 2>&1
}
log "start"
export -f exp; export BIN OUT SEEDS STEPS
timeout "${SECS:-170}" taskset -c "${NDCORES:-4-$((N - 1))}" bash -c "exp ndarray ndarray ${NJOBS:-8}" &
(
  timeout "${SECS:-170}" taskset -c "${CUDACORES:-0-3}" bash -c '
    exp cuda-default cuda "${CJOBS:-1}" FPMEM_TF32=on
    exp cuda-cublas cuda "${CJOBS:-1}" FPMEM_MATMUL=cublas
    exp cuda-f32 cuda "${CJOBS:-1}" FPMEM_TF32=off
    exp cuda-generic cuda "${CJOBS:-1}" FPMEM_GRU_KERNEL=generic'
) &
wait
log "ended"
find "$OUT/learns" -name '*.mpk' -delete
rm -rf "$OUT"/learns/*/datasets
tar czf "$OUT/learns.tgz" -C "$OUT" learns $(cd "$OUT" && ls learns-*.log) && rm -rf "$OUT/learns" "$OUT"/learns-*.log
log done
