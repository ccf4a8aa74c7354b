#!/usr/bin/env bash
# Where the first learning step's time goes on a cold machine: CubeCL's compilation log (one
# line per compiled kernel) and autotune log on stderr, each line prefixed with the seconds
# since the command started, for one `fpmem bench update` (METHOD, L, BACKEND; default
# fb-gru, 32, cuda; FPMEM: the binary, default $BIN/fpmem). Writes
# $OUT/first-call-<method>-<backend>-<binary>.txt and a summary (kernels compiled, autotune
# runs, lines per 10 s) to $OUT/first-call-summary.txt.
#
# The autotune results (small, unlike the PTX cache, which is not kept here) go to
# .cubecl-cache/autotune and come back as $OUT/autotune-cache.tar.gz; a later call that carries
# it as $BIN/autotune-cache.tar.gz starts from them (autotune skipped for every key it holds).
#
#   METHOD=fb-gru L=32 BACKEND=cuda FIRST_TIMEOUT=150 bash benches/gpu/first-call.sh
source "$(dirname "$0")/setup.sh"
METHOD=${METHOD:-fb-gru}; L=${L:-32}; BACKEND=${BACKEND:-cuda}; FPMEM=${FPMEM:-$BIN/fpmem}
TUNE=$PWD/.cubecl-cache/autotune
mkdir -p "$TUNE"
[ -f "$BIN/autotune-cache.tar.gz" ] && tar xzf "$BIN/autotune-cache.tar.gz" -C "$TUNE"
cat > cubecl.toml <<TOML
[compilation]
logger = { level = "basic", stderr = true }
[autotune]
logger = { level = "minimal", stderr = true }
cache = { file = "$TUNE" }
TOML
f="$OUT/first-call-$METHOD-$BACKEND-$(basename "$FPMEM").txt"
log "first call: $METHOD L=$L on $BACKEND (${FIRST_TIMEOUT:-150} s)"
timeout "${FIRST_TIMEOUT:-150}" "$FPMEM" bench update --backend "$BACKEND" --agent "$METHOD" \
    --window "$L" --warmup "${WARMUP:-1}" --steps "${STEPS:-3}" 2>&1 \
  | python3 -u -c '
import sys, time
t0 = time.time()
for line in sys.stdin:
    sys.stdout.write(f"{time.time() - t0:8.2f} {line}")
' > "$f"
{ echo "$(basename "$FPMEM") $METHOD L=$L $BACKEND: $(wc -l < "$f") lines"
  echo "compiled (lines with \"compil\"): $(grep -ci compil "$f")"
  echo "autotune lines: $(grep -ci autotun "$f")"
  echo "lines per 10 s:"; awk '{ b = int($1 / 10) * 10; n[b]++ } END { for (k in n) print k, n[k] }' "$f" | sort -n
  echo "last lines:"; tail -5 "$f" | cut -c1-300; } >> "$OUT/first-call-summary.txt"
tar czf "$OUT/autotune-cache.tar.gz" -C "$TUNE" .
echo "autotune cache: $(du -sh "$TUNE" | cut -f1)" >> "$OUT/first-call-summary.txt"
rm -f cubecl.toml
