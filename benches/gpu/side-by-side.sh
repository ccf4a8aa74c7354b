#!/usr/bin/env bash
# The CUDA-speed issue's acceptance measurements in one call, fpmem and our PyTorch reference
# side by side on the same warm machine: optionally `fpmem selftest --only $SELFTEST` first; then
# `fpmem bench update` for each of $CASES (each in its own process, so its `first_update_s` is
# that method's first-call compile time from a warm PTX cache, except the first) and
# `benches/torch_reference/update.py` for the same methods (part `update`); then the criterion
# memory-model bench (GRU, S4D, Transformer at [512, L, 512], L = 32 and 64, forward and
# forward + backward; $KINDS; settings $CRIT_ENV such as `FPMEM_MATMUL=cublas`; needs
# `memory-bench` in $BIN) and cuDNN / PyTorch at the same shapes
# (`benches/torch_reference/memory.py`) (part `memory`). $PARTS picks the parts (default both).
# Steps start only while the call has time left ($BUDGET seconds from the script's start,
# default 300). Writes selftest.txt, criterion.txt, torch_memory.jsonl, bench_update.jsonl,
# torch_update.jsonl (and their .err files) into $OUT/side-by-side.tgz, since the device tool
# returns at most 8 files a call; log.txt beside it.
source "$(dirname "$0")/setup.sh"
left() { [ "$SECONDS" -lt "${BUDGET:-300}" ]; }
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader >> "$OUT/machine.txt" 2>&1
has() { [[ " ${PARTS:-update memory} " == *" $1 "* ]]; }
# $SELFTEST: `fpmem selftest --only $SELFTEST --tol 1e-4` first (full f32), if set.
if [ -n "${SELFTEST:-}" ]; then
  log "selftest $SELFTEST"
  timeout "${SELFTEST_SECS:-60}" "$BIN/fpmem" selftest --backend cuda --only "$SELFTEST" --tol 1e-4 \
      > "$OUT/selftest.txt" 2>&1
  echo "rc $?" >> "$OUT/selftest.txt"
fi
# A case is `AGENT:L`, or `AGENT:L@K=V,K=V` to run it with those settings (e.g.
# `fb-gru:32@FPMEM_MATMUL=cublas`); a `{"marker": …}` line before each names it.
for spec in ${CASES:-fb-gru:32 fb-gru:64 fb-s4d:64 fb-transformer:64 fb-stack:4 hilp-stack:4 td3-gru:32}; do
  has update && left || break
  case=${spec%%@*}; env=""
  [ "$case" != "$spec" ] && env=${spec#*@} && env=${env//,/ }
  mark "$spec"
  BENV=$env bench_update "${CASE_SECS:-45}" --agent "${case%%:*}" --window "${case##*:}"
done
if has update && left; then
  log "torch reference (update)"
  timeout "${TORCH_SECS:-90}" python3 benches/torch_reference/update.py --warmup 3 --iters 10 \
      > "$OUT/torch_update.jsonl" 2> "$OUT/torch_update.err"
fi
if has memory && [ -x "$BIN/memory-bench" ] && left; then
  log "criterion memory models (cuda${CRIT_ENV:+, $CRIT_ENV})"
  env ${CRIT_ENV:-} FPMEM_BENCH_KINDS=${KINDS:-gru,s4d,transformer} FPMEM_BENCH_CUDA=cuda FPMEM_BENCH_SECONDS=2 timeout "${CRIT_SECS:-120}" "$BIN/memory-bench" \
      --bench --noplot cuda > "$OUT/criterion.txt" 2>&1
  log "torch reference (memory models)"
  timeout 60 python3 benches/torch_reference/memory.py --lens 32 64 --models gru s4d transformer > "$OUT/torch_memory.jsonl" \
      2> "$OUT/torch_memory.err"
fi
log done
( cd "$OUT" && files=$(ls | grep -v -e '^log.txt$' -e '\.tgz$') && tar czf side-by-side.tgz $files \
    && rm -f $files )
