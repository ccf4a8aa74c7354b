#!/usr/bin/env bash
# `fpmem bench update` for every method at the paper's configuration on CUDA, in one device
# call, against the first-call compile wall. Phase 1 starts every (method, L) at once, each in
# its own process (NVRTC compilation and autotuning are CPU-bound and CubeCL's caches are
# file-locked, so the processes fill one shared PTX/autotune cache in parallel); its timings are
# contended and are not reported. Phase 2 re-runs them one at a time from the warm cache: those
# are the numbers. Writes $OUT/update_phase1/*.txt, $OUT/bench_update.jsonl, and the cache back
# as $OUT/cubecl-cache.tar.gz. Expects the stripped CUDA `fpmem` in $BIN (see measure.sh).
source "$(dirname "$0")/setup.sh"
mkdir -p "$OUT/update_phase1"
export CUBECL_AUTOTUNE_LEVEL=${CUBECL_AUTOTUNE_LEVEL:-minimal}
CACHE=${CUBECL_CACHE:-.cubecl-cache}
mkdir -p "$CACHE"
[ -f "$BIN/cubecl-cache.tar.gz" ] && tar xzf "$BIN/cubecl-cache.tar.gz" -C "$CACHE"
[ -f cubecl.toml ] || printf '[compilation]\ncache = { file = "%s" }\n[autotune]\ncache = { file = "%s" }\n' \
    "$(cd "$CACHE" && pwd)" "$(cd "$CACHE" && pwd)" > cubecl.toml
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader > "$OUT/machine.txt" 2>&1
CASES=${CASES:-"fb-gru:32 fb-gru:64 fb-s4d:64 fb-transformer:64 fb-stack:4 hilp-stack:4 td3-gru:32"}
P1=${PHASE1_TIMEOUT:-330}
P2=${PHASE2_TIMEOUT:-60}
log "phase 1: $CASES in parallel (timeout $P1 s each)"
for c in $CASES; do
  m=${c%%:*}; w=${c##*:}
  ( timeout "$P1" "$BIN/fpmem" bench update --backend cuda --agent "$m" --window "$w" --warmup 2 --steps 3 \
      > "$OUT/update_phase1/$m-L$w.txt" 2>&1; echo "rc=$?" >> "$OUT/update_phase1/$m-L$w.txt" ) &
done
wait
log "phase 2: one at a time from the cache (timeout $P2 s each)"
for c in $CASES; do
  m=${c%%:*}; w=${c##*:}
  log "bench update $m L=$w"
  timeout "$P2" "$BIN/fpmem" bench update --backend cuda --agent "$m" --window "$w" --warmup 3 --steps 10 \
      >> "$OUT/bench_update.jsonl" 2>> "$OUT/bench_update.err" || echo "$m L=$w rc=$?" >> "$OUT/bench_update.err"
done
tar czf "$OUT/cubecl-cache.tar.gz" -C "$CACHE" . 2>/dev/null
log "done (cache $(du -sh "$CACHE" | cut -f1))"
