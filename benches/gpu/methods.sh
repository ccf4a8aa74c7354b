#!/usr/bin/env bash
# Every method's learning step at the paper's configuration with one fpmem binary, and our
# PyTorch reference in the same call (the CUDA-speed issue's side-by-side table). Optionally an
# older `fpmem` in $BASE runs FB-GRU L = 32 first, with $BASE_ENV (e.g. `FPMEM_FUSED_LN=fused`)
# in its environment, so that one change is compared on the same warm machine. Steps start only
# while the call has time left ($BUDGET seconds, default 300). Expects stripped no-autotune
# CUDA builds; writes $OUT/bench_update.jsonl (markers say which binary), torch_update.jsonl.
source "$(dirname "$0")/setup.sh"
left() { [ "$SECONDS" -lt "${BUDGET:-300}" ]; }
b() { left || return 0; F=$1 bench_update "${@:2}"; }
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader > "$OUT/machine.txt" 2>&1
if [ -n "${BASE:-}" ]; then
  mark "base: $BASE/fpmem ${BASE_ENV:-}"
  BENV="${BASE_ENV:-}" b "$BASE/fpmem" 40 --agent fb-gru --window 32
fi
mark "new: $BIN/fpmem"
for spec in ${CASES:-fb-gru:32 fb-gru:64 fb-s4d:64 fb-transformer:64 fb-stack:4 hilp-stack:4 td3-gru:32}; do
  b "$BIN/fpmem" 40 --agent "${spec%%:*}" --window "${spec##*:}"
done
log "torch reference (update, every method)"
left && timeout "${TORCH_SECS:-120}" python3 benches/torch_reference/update.py --warmup 3 --iters 10 \
    > "$OUT/torch_update.jsonl" 2> "$OUT/torch_update.err"
log done
