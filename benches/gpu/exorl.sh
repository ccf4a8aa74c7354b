#!/usr/bin/env bash
# The reduced ExORL dynamics experiment on a GPU (the ExORL issue's "What to build" 4): the
# medium walker-occluded run of RESULTS.md (FB-GRU and FB-stack, RND data, `configs/popgym-medium.toml`
# over the `reduced` preset) with more learning steps than the CPU box affords, trained with
# `--backend cuda`, the two runs side by side on the one GPU (`--jobs 2`). Expects a stripped
# CUDA + MuJoCo `fpmem` in $BIN, `.mujoco/` and the RND datasets of the CPU run
# (`runs/exorl-rnd/datasets`, carried; reused, not collected again). The experiment stops at
# $SECS seconds (default 500); its finished runs and the evaluations of unfinished ones come
# back under $OUT/exorl-gpu (checkpoints excluded), and `fpmem report` makes the tables from them.
source "$(dirname "$0")/setup.sh"
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader > "$OUT/machine.txt" 2>&1
nproc >> "$OUT/machine.txt"
log "experiment dynamics (cuda)"
timeout "${SECS:-500}" "$BIN/fpmem" experiment dynamics --domains walker-occluded \
    --methods fb-gru,fb-stack --seeds "${SEEDS:-0}" --preset reduced --config configs/popgym-medium.toml \
    --steps "${STEPS:-16000}" --eval-every "${EVERY:-4000}" --rollouts 5 --episodes 40 --explorer rnd \
    --rnd-hidden 256 --rnd-batch 256 --jobs 2 --backend cuda --datasets runs/exorl-rnd/datasets \
    --out "$OUT/exorl-gpu" > "$OUT/exorl.log" 2>&1
echo "rc $?" >> "$OUT/exorl.log"
log "experiment ended"
find "$OUT/exorl-gpu" -name '*.mpk' -delete
rm -rf "$OUT/exorl-gpu/datasets"
log done
