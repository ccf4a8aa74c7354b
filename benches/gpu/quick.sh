#!/usr/bin/env bash
# The shortest useful device call for the off-by-default fast paths, for a session with little
# device budget left: `selftest` of the fused GRU with the tile steps (TF32, forward and backward)
# and of the optimiser kernels (per tensor and multi-tensor), then FB-GRU L = 32 at the default,
# with `FPMEM_GRU_TILE=on` and with both it and `FPMEM_MULTI_TENSOR=on`, and FB-STACK with and
# without the multi-tensor launches. Steps start only while the call has time left ($BUDGET
# seconds, default 200). Writes $OUT/selftest.txt and $OUT/bench_update.jsonl (with markers).
source "$(dirname "$0")/setup.sh"
left() { [ "$SECONDS" -lt "${BUDGET:-200}" ]; }
b() {
  left || return 0
  local env_=$1; shift
  mark "${env_:-default}"
  BENV=$env_ bench_update 45 "$@"
}
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader > "$OUT/machine.txt" 2>&1
log "selftest fused-gru (tile, TF32), fused-optim"
FPMEM_GRU_TILE=on timeout 70 "$BIN/fpmem" selftest --backend cuda --only fused-gru,fused-optim \
    --tf32 --tol 1e-3 > "$OUT/selftest.txt" 2>&1
b "" --agent fb-gru --window 32
b FPMEM_GRU_TILE=on --agent fb-gru --window 32
b "FPMEM_GRU_TILE=on FPMEM_MULTI_TENSOR=on" --agent fb-gru --window 32
b "" --agent fb-stack --window 4
b FPMEM_MULTI_TENSOR=on --agent fb-stack --window 4
log done
