#!/usr/bin/env bash
# The S4D's correctness on CUDA and where its criterion time goes, on one warm machine:
# `fpmem selftest --only fused-s4d,s4d` (full f32; the fused kernel ≡ its tensor-op form and the
# S4D conformance checks), the FB-S4D L = 64 learning step, then the criterion S4D forward +
# backward at [512, 64, 512] (cuBLAS products) under Nsight Compute: $NCU_SKIP launches skipped
# (default 600: the warm-up), then $NCU_COUNT kernels timed (default 400, a few iterations).
# Results in $OUT/selftest-s4d.txt, bench_update.jsonl, ncu-criterion-s4d.csv
# (`python3 scripts/ncu_summary.py FILE` groups it). Each part starts only while fewer than
# $BUDGET seconds (default 200) have passed.
source "$(dirname "$0")/setup.sh"
left() { [ "$SECONDS" -lt "${BUDGET:-200}" ]; }
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader >> "$OUT/machine.txt" 2>&1
log "selftest fused-s4d,s4d"
timeout 60 "$BIN/fpmem" selftest --backend cuda --only fused-s4d,s4d --tol 1e-4 \
    > "$OUT/selftest-s4d.txt" 2>&1
echo "rc $?" >> "$OUT/selftest-s4d.txt"
if left; then
  mark "fb-s4d $BIN"
  bench_update 30 --agent fb-s4d --window 64
fi
if [ -x "$BIN/memory-bench" ] && left; then
  log "ncu criterion s4d L64 forward_backward"
  FPMEM_MATMUL=cublas FPMEM_BENCH_KINDS=s4d FPMEM_BENCH_CUDA=cuda FPMEM_BENCH_SECONDS=1 \
      ncu_times "${NCU_SECS:-120}" --launch-skip "${NCU_SKIP:-600}" --launch-count "${NCU_COUNT:-400}" \
      "$BIN/memory-bench" --bench --noplot 'N512_L64_D512/s4d/forward_backward' \
      > "$OUT/ncu-criterion-s4d.csv" 2> "$OUT/ncu-criterion-s4d.err"
  echo "rc $?" >> "$OUT/ncu-criterion-s4d.err"
fi
log done
