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
# default 300). Writes selftest.txt, host-*.txt, criterion.txt, torch_memory.jsonl,
# bench_update.jsonl, torch_update.jsonl (and their .err files) into $OUT/side-by-side.tgz, since the device tool
# returns at most 8 files a call; log.txt beside it.
source "$(dirname "$0")/setup.sh"
left() { [ "$SECONDS" -lt "${BUDGET:-300}" ]; }
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader >> "$OUT/machine.txt" 2>&1
has() { [[ " ${PARTS:-update memory} " == *" $1 "* ]]; }
# $SELFTEST: `fpmem selftest --only $SELFTEST --tol 1e-4` first (full f32), if set;
# $SELFTEST_ARGS replaces `--tol 1e-4` (e.g. `--tf32 --tol 1e-3`: the cuBLAS paths need TF32);
# $SELFTEST_BIN (default $BIN/fpmem) is the binary.
if [ -n "${SELFTEST:-}" ]; then
  log "selftest $SELFTEST"
  timeout "${SELFTEST_SECS:-60}" "${SELFTEST_BIN:-$BIN/fpmem}" selftest --backend cuda --only "$SELFTEST" ${SELFTEST_ARGS:---tol 1e-4} \
      > "$OUT/selftest.txt" 2>&1
  echo "rc $?" >> "$OUT/selftest.txt"
fi
# $PROFILES: `AGENT:L` cases whose host threads are sampled (`bench update --host-profile`,
# a build with the `host-profile` feature; $PROFILE_BIN, default $BIN/fpmem) into host-AGENT-L.txt.
for spec in ${PROFILES:-}; do
  left || break
  log "host profile $spec"
  timeout "${PROFILE_SECS:-60}" "${PROFILE_BIN:-$BIN/fpmem}" bench update --backend cuda --warmup 2 --steps 5 \
      --agent "${spec%%:*}" --window "${spec##*:}" --host-profile "$OUT/host-${spec%%:*}-${spec##*:}.txt" \
      >> "$OUT/host_profile.jsonl" 2>> "$OUT/host_profile.err"
  echo "rc $? $spec" >> "$OUT/host_profile.err"
done
# A case is `AGENT:L`, or `AGENT:L@K=V,K=V` to run it with those settings (e.g.
# `fb-gru:32@FPMEM_MATMUL=cublas`); a `{"marker": …}` line before each names it.
for spec in ${CASES:-fb-gru:32 fb-gru:64 fb-s4d:64 fb-transformer:64 fb-stack:4 hilp-stack:4 td3-gru:32}; do
  has update && left || break
  case=${spec%%@*}; env=""; f=$BIN/fpmem
  [ "$case" != "$spec" ] && env=${spec#*@} && env=${env//,/ }
  # A setting `BIN=PATH` runs the fpmem binary PATH for this case (two builds side by side).
  for w in $env; do case $w in BIN=*) f=${w#BIN=} ;; esac; done
  env=$(for w in $env; do case $w in BIN=*) ;; *) printf '%s ' "$w" ;; esac; done)
  mark "$spec"
  # $CASE_SECS (default 90): the multi-tensor Adam/Polyak kernels, on by default on CUDA, kept
  # a cold machine's first FB-Transformer process from its first update for > 60 s (2026-12-24).
  F=$f BENV=$env bench_update "${CASE_SECS:-90}" --agent "${case%%:*}" --window "${case##*:}"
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
