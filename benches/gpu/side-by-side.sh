#!/usr/bin/env bash
# The CUDA-speed issue's acceptance measurements in one call, fpmem and our PyTorch reference
# side by side on the same warm machine: the criterion memory-model bench (GRU, S4D,
# Transformer at [512, L, 512], L = 32 and 64, forward and forward + backward; $KINDS; needs `memory-bench` in $BIN) and cuDNN / PyTorch at the same
# shapes (`benches/torch_reference/memory.py`), then `fpmem bench update` for every method at
# the default (each in its own process, so its `first_update_s` is that method's first-call
# compile time from a warm PTX cache, except the first), then `benches/torch_reference/update.py`
# for the same methods. Steps start only while the call has time left ($BUDGET seconds from the
# script's start, default 300). Writes criterion.txt, torch_memory.jsonl, bench_update.jsonl,
# torch_update.jsonl (and their .err files) into $OUT/side-by-side.tgz, since the device tool
# returns at most 8 files a call; log.txt beside it.
source "$(dirname "$0")/setup.sh"
left() { [ "$SECONDS" -lt "${BUDGET:-300}" ]; }
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader >> "$OUT/machine.txt" 2>&1
for spec in ${CASES:-fb-gru:32 fb-gru:64 fb-s4d:64 fb-transformer:64 fb-stack:4 hilp-stack:4 td3-gru:32}; do
  left || break
  bench_update 45 --agent "${spec%%:*}" --window "${spec##*:}"
done
if left; then
  log "torch reference (update)"
  timeout "${TORCH_SECS:-90}" python3 benches/torch_reference/update.py --warmup 3 --iters 10 \
      > "$OUT/torch_update.jsonl" 2> "$OUT/torch_update.err"
fi
if [ -x "$BIN/memory-bench" ] && left; then
  log "criterion memory models (cuda)"
  FPMEM_BENCH_KINDS=${KINDS:-gru,s4d,transformer} FPMEM_BENCH_CUDA=cuda FPMEM_BENCH_SECONDS=2 timeout "${CRIT_SECS:-120}" "$BIN/memory-bench" \
      --bench --noplot cuda > "$OUT/criterion.txt" 2>&1
  log "torch reference (memory models)"
  timeout 60 python3 benches/torch_reference/memory.py --lens 32 64 --models gru s4d transformer > "$OUT/torch_memory.jsonl" \
      2> "$OUT/torch_memory.err"
fi
log done
( cd "$OUT" && files=$(ls | grep -v -e '^log.txt$' -e '\.tgz$') && tar czf side-by-side.tgz $files \
    && rm -f $files )
