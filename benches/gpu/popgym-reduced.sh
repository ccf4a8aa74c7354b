#!/usr/bin/env bash
# The POPGym reduced-scale grid of RESULTS.md in one device call: `fpmem experiment popgym
# --preset reduced --steps 1000` (6 methods x 5 Hard environments x 3 seeds, ndarray backend,
# one thread per run, as on the CPU box) on the machine's CPU cores 2.., while the GPU times
# learning steps at the paper preset on cores 0-1 (`fpmem bench update`, CASES). The grid is
# resumable: a second call with the same carried files continues it.
#
# Expects the stripped `fpmem` built with `--features ndarray,cuda` in $BIN (bins.tar.xz) and,
# when DATASETS is set, the per-environment datasets in $DATASETS/<env>/<explorer>/ (what
# `fpmem experiment popgym` writes under <out>/datasets; carried, so that the grid trains on the
# same data as the CPU box). Writes $OUT/log.txt, $OUT/popgym.{txt,err}, $OUT/bench_update.jsonl,
# $OUT/report/ (table.md, table.csv, curves.png) and the runs' text files as $OUT/runs.tar.gz.
source "$(dirname "$0")/setup.sh"
N=$(nproc)
RUNS=${RUNS:-runs/popgym}
mkdir -p "$RUNS"
if [ -n "${DATASETS:-}" ] && [ ! -e "$RUNS/datasets" ]; then
  cp -r "$DATASETS" "$RUNS/datasets"
fi
T=${EXPERIMENT_TIMEOUT:-500}
log "machine: $(nvidia-smi --query-gpu=name --format=csv,noheader), $N cores, cwd $PWD"
log "popgym grid on cores 2-$((N - 1)), ${JOBS:-$((N - 2))} runs at a time"
( RAYON_NUM_THREADS=1 timeout "$T" taskset -c 2-$((N - 1)) "$BIN/fpmem" experiment popgym \
    --preset reduced --steps ${STEPS:-1000} --jobs ${JOBS:-$((N - 2))} ${EXTRA:-} --out "$RUNS" \
    > "$OUT/popgym.txt" 2> "$OUT/popgym.err"; echo "rc=$?" >> "$OUT/popgym.txt" ) &
GRID=$!
for c in ${CASES:-"fb-gru:64:2 td3-gru:64:2 fb-gru:32:1 fb-stack:4:1"}; do
  IFS=: read -r m w layers <<< "$c"
  mark "$m L=$w layers=$layers"
  log "bench update $m L=$w, $layers GRU layers (cores 0-1)"
  timeout "${UPDATE_TIMEOUT:-150}" taskset -c 0,1 "$BIN/fpmem" bench update --backend cuda \
      --agent "$m" --window "$w" --gru-layers "$layers" --warmup 3 --steps 20 \
      >> "$OUT/bench_update.jsonl" 2>> "$OUT/bench_update.err" \
      || echo "$m L=$w rc=$?" >> "$OUT/bench_update.err"
done
wait "$GRID"
log "grid: $(tail -1 "$OUT/popgym.txt")"
"$BIN/fpmem" report "$RUNS" --out "$OUT/report" > "$OUT/report.txt" 2>&1
for d in "$RUNS"/datasets/*/*/buffer; do
  echo "== $d" >> "$OUT/coverage.txt"
  "$BIN/fpmem" dataset coverage "$d" >> "$OUT/coverage.txt" 2>&1
done
find "$RUNS" -name datasets -prune -o \( -name '*.jsonl' -o -name config.toml \) -print \
  | tar czf "$OUT/runs.tar.gz" -T -
log "done"
