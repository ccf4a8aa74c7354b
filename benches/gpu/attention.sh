#!/usr/bin/env bash
# The FB-Transformer launch cuts of 2026-12-23 (the fused causal attention,
# `src/memory/attention.rs`, and every Transformer LayerNorm through the fused LN kernels,
# `fp::ln_tanh::layer_norm`) on one warm machine: `fpmem selftest --only
# fused-attention,fused-ln,transformer --tf32 --tol 1e-3` (the kernels ≡ the tensor-op forms on
# CUDA, the Transformer's conformance checks through them), then the FB-Transformer L = 64
# learning step with $BIN/fpmem by default, with `FPMEM_FUSED_ATTN=generic`, and with both
# switches generic, alternated twice. Each part is skipped once $BUDGET seconds (default 120)
# have passed. Results in $OUT/bench_update.jsonl and $OUT/selftest-attention.txt.
source "$(dirname "$0")/setup.sh"
left() { [ "$SECONDS" -lt "${BUDGET:-120}" ]; }
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader >> "$OUT/machine.txt" 2>&1
log "selftest fused-attention,fused-ln,transformer"
timeout 60 "$BIN/fpmem" selftest --backend cuda --only fused-attention,fused-ln,transformer \
    --tf32 --tol 1e-3 > "$OUT/selftest-attention.txt" 2>&1
echo "rc $?" >> "$OUT/selftest-attention.txt"
for round in 1 2; do
  left || break
  mark "round $round: default"
  bench_update 40 --agent fb-transformer --window "${WINDOW:-64}"
  left || break
  mark "round $round: FPMEM_FUSED_ATTN=generic"
  BENV=FPMEM_FUSED_ATTN=generic bench_update 40 --agent fb-transformer --window "${WINDOW:-64}"
  left || break
  mark "round $round: FPMEM_FUSED_ATTN=generic FPMEM_FUSED_LN=generic"
  BENV="FPMEM_FUSED_ATTN=generic FPMEM_FUSED_LN=generic" \
      bench_update 40 --agent fb-transformer --window "${WINDOW:-64}"
done
log done
