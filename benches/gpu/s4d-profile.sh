#!/usr/bin/env bash
# The S4D on CUDA, one warm machine: `fpmem selftest --only fused-s4d,fused-gelu-glu,s4d` (full
# f32: the fused kernels ≡ their tensor-op forms, the S4D conformance checks), the FB-S4D L = 64
# learning step with the fused GELU/GLU and without (`FPMEM_FUSED_ACT=off`), the criterion S4D
# at [512, L, 512] (cuBLAS products) both ways and cuDNN's GRU beside it, then the criterion S4D
# forward + backward at L = 64 under Nsight Compute: $NCU_SKIP launches skipped (default 600:
# the warm-up), then $NCU_COUNT kernels timed (default 400, a few iterations). Results in
# $OUT/selftest-s4d.txt, bench_update.jsonl, criterion-s4d-*.txt, torch_gru.jsonl and
# ncu-criterion-s4d.csv (`python3 scripts/ncu_summary.py FILE` groups it). Each part starts only
# while fewer than $BUDGET seconds (default 240) have passed.
source "$(dirname "$0")/setup.sh"
left() { [ "$SECONDS" -lt "${BUDGET:-240}" ]; }
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader >> "$OUT/machine.txt" 2>&1
log "selftest fused-s4d,fused-gelu-glu,s4d"
timeout "${SELFTEST_SECS:-60}" "$BIN/fpmem" selftest --backend cuda \
    --only fused-s4d,fused-gelu-glu,s4d --tol 1e-4 > "$OUT/selftest-s4d.txt" 2>&1
echo "rc $?" >> "$OUT/selftest-s4d.txt"
for act in on off; do
  left || break
  mark "fb-s4d FPMEM_FUSED_ACT=$act"
  BENV=FPMEM_FUSED_ACT=$act bench_update 30 --agent fb-s4d --window 64
done
if [ -x "$BIN/memory-bench" ]; then
  for act in on off; do
    left || break
    log "criterion s4d FPMEM_FUSED_ACT=$act (cuBLAS)"
    FPMEM_FUSED_ACT=$act FPMEM_MATMUL=cublas FPMEM_BENCH_KINDS=s4d FPMEM_BENCH_CUDA=cuda \
        FPMEM_BENCH_SECONDS=1 timeout 60 "$BIN/memory-bench" --bench --noplot cuda \
        > "$OUT/criterion-s4d-$act.txt" 2>&1
  done
  left && timeout 50 python3 benches/torch_reference/memory.py --lens 32 64 --models gru \
      > "$OUT/torch_gru.jsonl" 2> "$OUT/torch_gru.err"
  if left; then
    log "ncu criterion s4d L64 forward_backward"
    FPMEM_MATMUL=cublas FPMEM_BENCH_KINDS=s4d FPMEM_BENCH_CUDA=cuda FPMEM_BENCH_SECONDS=1 \
        ncu_times "${NCU_SECS:-100}" --launch-skip "${NCU_SKIP:-600}" --launch-count "${NCU_COUNT:-400}" \
        "$BIN/memory-bench" --bench --noplot 'N512_L64_D512/s4d/forward_backward' \
        > "$OUT/ncu-criterion-s4d.csv" 2> "$OUT/ncu-criterion-s4d.err"
    echo "rc $?" >> "$OUT/ncu-criterion-s4d.err"
  fi
fi
log done
