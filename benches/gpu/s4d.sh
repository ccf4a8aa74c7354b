#!/usr/bin/env bash
# The S4D changes of 2026-12-21 (rows::linear mixing, last-token/state-only top layer, the fused
# convolution kernel `K`, `src/memory/s4d_fused.rs`) on one warm machine: the FB-S4D L = 64
# learning step with $BIN/fpmem, `fpmem selftest --only fused-s4d,s4d` (the fused kernel ≡ its
# tensor-op form and the S4D conformance checks on CUDA), then the same step with the binaries
# of $OLD (space-separated folders holding an older `fpmem`, side by side) and with
# `FPMEM_FUSED_S4D=off`, then (if $BIN has `memory-bench`) the criterion models with cuBLAS
# and cuDNN's GRU, then $CASES (default `fb-transformer:64`). Each part is skipped once
# $BUDGET seconds (default 90) have passed. Results in $OUT/bench_update.jsonl and
# $OUT/selftest-s4d.txt, criterion-s4d.txt, torch_gru.jsonl.
source "$(dirname "$0")/setup.sh"
left() { [ "$SECONDS" -lt "${BUDGET:-90}" ]; }
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader >> "$OUT/machine.txt" 2>&1
mark "new $BIN"
bench_update 30 --agent fb-s4d --window 64
if left; then
  log "selftest fused-s4d,s4d"
  timeout 40 "$BIN/fpmem" selftest --backend cuda --only fused-s4d,s4d --tol 1e-3 \
      > "$OUT/selftest-s4d.txt" 2>&1
  echo "rc $?" >> "$OUT/selftest-s4d.txt"
fi
for old in ${OLD:-}; do
  left || break
  mark "old $old"
  F=$old/fpmem bench_update 30 --agent fb-s4d --window 64
done
if left; then
  mark "new, FPMEM_FUSED_S4D=off"
  BENV=FPMEM_FUSED_S4D=off bench_update 30 --agent fb-s4d --window 64
fi
# The criterion S4D (and GRU, Transformer) at [512, L, 512] with cuBLAS products, and cuDNN's
# GRU beside it (the issue's "S4D and Transformer faster than it"), if $BIN has `memory-bench`.
if [ -x "$BIN/memory-bench" ] && left; then
  log "criterion s4d,gru,transformer (cuBLAS)"
  FPMEM_MATMUL=cublas FPMEM_BENCH_KINDS=${KINDS:-s4d,gru,transformer} FPMEM_BENCH_CUDA=cuda \
      FPMEM_BENCH_SECONDS=1 timeout 90 "$BIN/memory-bench" --bench --noplot cuda \
      > "$OUT/criterion-s4d.txt" 2>&1
  left && timeout 50 python3 benches/torch_reference/memory.py --lens 32 64 --models gru \
      > "$OUT/torch_gru.jsonl" 2> "$OUT/torch_gru.err"
fi
for spec in ${CASES:-fb-transformer:64}; do
  left || break
  mark "new $spec"
  bench_update 40 --agent "${spec%%:*}" --window "${spec##*:}"
done
log done
