#!/usr/bin/env bash
# The reduced ExORL dynamics experiment on a GPU (the ExORL issue's "What to build" 4): the
# medium walker-occluded run of RESULTS.md (FB-GRU and FB-stack, RND data, `configs/popgym-medium.toml`
# over the `reduced` preset) with more learning steps than the CPU box affords, trained with
# `--backend cuda`, the two runs side by side on the one GPU (`--jobs 2`). Expects a stripped
# CUDA + MuJoCo `fpmem` in $BIN, `.mujoco/` and the RND datasets of the CPU run
# (`runs/exorl-rnd/datasets`, carried; reused, not collected again). The experiment stops at
# $SECS seconds (default 500); its finished runs and the evaluations and checkpoints (≈ 1 MB a
# run) of unfinished ones come back as $OUT/exorl-gpu.tgz (the device tool returns files only a
# few folders deep), and `fpmem report` makes the tables from them. A later call continues them:
# carry the unpacked folder and name it in $FROM (it is copied to $OUT/exorl-gpu first; the
# experiment resumes every unfinished run from its checkpoint).
# $SEEDS (default 0), $STEPS (16000), $EVERY (4000), $JOBS (2) and $ROLLOUTS per task and K
# (default 10, the paper's; the 2026-12-15 run had 5, too few to rank the methods) set the grid;
# $METHODS (default fb-gru,fb-stack) the methods; PROCS=1 runs each run in its own process.
source "$(dirname "$0")/setup.sh"
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader > "$OUT/machine.txt" 2>&1
nproc >> "$OUT/machine.txt"
for t in perf nsys py-spy ncu; do echo "$t: $(command -v $t || ls /opt/nvidia/nsight-*/*/$t /usr/local/cuda/bin/$t 2>/dev/null | head -1)"; done >> "$OUT/machine.txt"
if [ -n "${FROM:-}" ]; then mkdir -p "$OUT/exorl-gpu" && cp -r "$FROM"/. "$OUT/exorl-gpu"/; fi
# `dyn SEEDS METHODS JOBS LOG`: the experiment for those seeds and methods, stopped at $SECS.
dyn() {
  timeout "${SECS:-500}" "$BIN/fpmem" experiment dynamics --domains walker-occluded \
      --methods "$2" --seeds "$1" --preset reduced --config configs/popgym-medium.toml \
      --steps "${STEPS:-16000}" --eval-every "${EVERY:-4000}" --rollouts "${ROLLOUTS:-10}" --episodes 40 --explorer rnd \
      --rnd-hidden 256 --rnd-batch 256 --jobs "$3" --backend cuda --datasets runs/exorl-rnd/datasets \
      --out "$OUT/exorl-gpu" > "$4" 2>&1
  echo "rc $?" >> "$4"
}
METHODS=${METHODS:-fb-gru,fb-stack}
SEEDS=${SEEDS:-0}
if [ -n "${PROCS:-}" ]; then
  # PROCS=1: every (method, seed) run in a process of its own, all at once. The runs of one
  # process share CubeCL's one device thread, which bounds a learning step on CUDA (BENCHMARKS.md,
  # host profiles), so separate processes overlap on the GPU where `--jobs` threads queue.
  log "experiment dynamics (cuda), one process per run: seeds $SEEDS, methods $METHODS"
  for s in ${SEEDS//,/ }; do for m in ${METHODS//,/ }; do
    dyn "$s" "$m" 1 "$OUT/exorl-$m-$s.log" &
  done; done
  wait
  cat "$OUT"/exorl-*-*.log > "$OUT/exorl.log" && rm -f "$OUT"/exorl-*-*.log
else
  log "experiment dynamics (cuda)"
  dyn "$SEEDS" "$METHODS" "${JOBS:-2}" "$OUT/exorl.log"
fi
log "experiment ended"
rm -rf "$OUT/exorl-gpu/datasets"
tar czf "$OUT/exorl-gpu.tgz" -C "$OUT" exorl-gpu && rm -rf "$OUT/exorl-gpu"
log done
