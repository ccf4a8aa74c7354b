#!/usr/bin/env bash
# One device call for the persistent GRU kernels (src/memory/gru_persistent.rs): correctness on
# CUDA (fused ≡ generic, persistent and per-step paths), FB-GRU / TD3-GRU steps with the
# persistent kernels against the per-step kernels (FPMEM_GRU_PERSISTENT=off) in the same binary,
# and Nsight Compute per-kernel times of one FB-GRU step for both (`scripts/ncu_summary.py`).
# Expects the stripped no-autotune CUDA binary `fpmem` in $BIN (see kernels.sh); writes to $OUT.
source "$(dirname "$0")/setup.sh"
F="$BIN/fpmem"
b() { bench_update "$@"; }
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader > "$OUT/machine.txt" 2>&1
log "selftest fused-gru (persistent kernels), generated CUDA sources logged"
[ -f cubecl.toml ] && mv cubecl.toml cubecl.toml.saved
printf '[compilation.logger]\nlevel = "full"\nfile = "%s"\n' "$PWD/kernels.log" > cubecl.toml
timeout 120 "$F" selftest --backend cuda --only fused-gru > "$OUT/selftest_persistent.txt" 2>&1; echo "rc $?" >> "$OUT/selftest_persistent.txt"
rm cubecl.toml; [ -f cubecl.toml.saved ] && mv cubecl.toml.saved cubecl.toml
grep -c threadfence kernels.log > "$OUT/fences.txt" 2>&1; xz -c kernels.log > "$OUT/kernels.log.xz"
log "selftest fused-gru (per-step kernels)"
FPMEM_GRU_PERSISTENT=off timeout 90 "$F" selftest --backend cuda --only fused-gru > "$OUT/selftest_perstep.txt" 2>&1; echo "rc $?" >> "$OUT/selftest_perstep.txt"
b 60 --agent fb-gru --window 32 --phases
FPMEM_GRU_PERSISTENT=off b 60 --agent fb-gru --window 32
b 40 --agent fb-gru --window 64
FPMEM_GRU_PERSISTENT=off b 40 --agent fb-gru --window 64
b 40 --agent td3-gru --window 32
for mode in on off; do
  log "ncu fb-gru L 32, persistent $mode"
  FPMEM_GRU_PERSISTENT=$mode ncu_times 120 "$F" bench update --backend cuda --agent fb-gru --window 32 --warmup 0 --steps 1 \
    > "$OUT/ncu-fb-gru-32-$mode.csv" 2> "$OUT/ncu-$mode.err"; echo "rc $?" >> "$OUT/ncu-$mode.err"
done
log done
