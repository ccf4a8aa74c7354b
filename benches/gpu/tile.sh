#!/usr/bin/env bash
# fpmem's tile kernels on a GPU (`fpmem::matmul::Kernel::Tile`, src/matmul/tile_kernel.rs, and
# with `FPMEM_GRU_TILE=on` the one-launch GRU forward step of src/memory/gru_tile_kernel.rs), in
# one call: correctness first (`selftest` precise-matmul, where the tile with TF32 is judged
# at TILE_TF32_TOL; the fused GRU with the tile and TF32 against the generic GRU), `bench ops`
# for Burn's product and the tile, then learning steps with `FPMEM_GRU_TILE` off and on (and
# `FPMEM_MATMUL=tile` for every product; `FPMEM_MULTI_TENSOR=on`, the multi-tensor Adam and
# Polyak launches, for FB-stack and with the tile for FB-GRU), every method at the default, and our PyTorch
# reference last (the side-by-side table). Steps start only while the call has time left
# ($BUDGET seconds, default 420). Writes $OUT/bench_update.jsonl (markers say which setting),
# selftest_*.txt, ops.jsonl, criterion*.txt, torch_memory.jsonl, torch_update.jsonl.
source "$(dirname "$0")/setup.sh"
left() { [ "$SECONDS" -lt "${BUDGET:-420}" ]; }
b() { left || return 0; bench_update "$@"; }
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader > "$OUT/machine.txt" 2>&1
log "selftest precise-matmul"
timeout 90 "$BIN/fpmem" selftest --backend cuda --only precise-matmul > "$OUT/selftest_matmul.txt" 2>&1
log "selftest fused-gru with the tile, TF32"
FPMEM_GRU_TILE=on timeout 60 "$BIN/fpmem" selftest --backend cuda --only fused-gru --tf32 --tol 1e-3 \
    > "$OUT/selftest_gru_tile.txt" 2>&1
log "selftest fused-optim (per tensor and multi-tensor)"
timeout 60 "$BIN/fpmem" selftest --backend cuda --only fused-optim > "$OUT/selftest_optim.txt" 2>&1
log "bench ops (burn, tile)"
timeout 60 "$BIN/fpmem" bench ops --backend cuda --kernels burn,tile > "$OUT/ops.jsonl" 2> "$OUT/ops.err"
mark "default"
b 40 --agent fb-gru --window 32
mark "FPMEM_GRU_TILE=on"
BENV=FPMEM_GRU_TILE=on b 40 --agent fb-gru --window 32 --phases
mark "FPMEM_MULTI_TENSOR=on"
BENV=FPMEM_MULTI_TENSOR=on b 40 --agent fb-stack --window 4
mark "default"
b 40 --agent fb-stack --window 4
mark "FPMEM_GRU_TILE=on FPMEM_MULTI_TENSOR=on"
BENV="FPMEM_GRU_TILE=on FPMEM_MULTI_TENSOR=on" b 40 --agent fb-gru --window 32
# The criterion GRU ([512, 64, 512], 2 layers, forward + backward) with the tile off and on, and
# cuDNN's nn.GRU at the same shape (the issue's 1.5× criterion), if $BIN has `memory-bench`.
if [ -x "$BIN/memory-bench" ] && left; then
  log "criterion GRU, tile off / on"
  FPMEM_BENCH_KINDS=gru FPMEM_BENCH_CUDA=cuda FPMEM_BENCH_SECONDS=2 timeout 60 "$BIN/memory-bench" \
      --bench --noplot cuda > "$OUT/criterion.txt" 2>&1
  FPMEM_GRU_TILE=on FPMEM_BENCH_KINDS=gru FPMEM_BENCH_CUDA=cuda FPMEM_BENCH_SECONDS=2 timeout 60 \
      "$BIN/memory-bench" --bench --noplot cuda > "$OUT/criterion_tile.txt" 2>&1
  timeout 40 python3 benches/torch_reference/memory.py --models gru > "$OUT/torch_memory.jsonl" \
      2> "$OUT/torch_memory.err"
fi
BENV=FPMEM_GRU_TILE=on b 40 --agent fb-gru --window 64
BENV=FPMEM_GRU_TILE=on b 40 --agent td3-gru --window 32
mark "FPMEM_MATMUL=tile"
BENV=FPMEM_MATMUL=tile b 40 --agent fb-gru --window 32
mark "default"
for spec in ${CASES:-fb-gru:64 fb-s4d:64 fb-transformer:64 fb-stack:4 hilp-stack:4 td3-gru:32}; do
  b 40 --agent "${spec%%:*}" --window "${spec##*:}"
done
log "torch reference (update, every method)"
[ "$SECONDS" -lt "${TORCH_BY:-480}" ] && timeout "${TORCH_SECS:-100}" python3 benches/torch_reference/update.py \
    --warmup 3 --iters 10 > "$OUT/torch_update.jsonl" 2> "$OUT/torch_update.err"
log done
