#!/usr/bin/env bash
# All GPU measurements of BENCHMARKS.md in one device call (the device tool's machine: one
# NVIDIA H100/H200, CUDA 13, PyTorch installed, no network). Expects the stripped CUDA
# binaries `fpmem` and `memory-bench` (the criterion bench binary of benches/memory.rs) in
# $BIN (default .cuda-bin, unpacked from bins.tar.xz if needed) and writes everything to $OUT.
#
#   CUDARC_CUDA_VERSION=13000 cargo build --release --features cuda --bin fpmem
#   CUDARC_CUDA_VERSION=13000 cargo bench --features cuda --bench memory --no-run
#   (strip both, tar + xz them into .cuda-bin/bins.tar.xz, carry .cuda-bin)
set -u
BIN=${BIN:-.cuda-bin}
OUT=${OUT:-out}
mkdir -p "$OUT"
[ -f "$BIN/fpmem" ] || (cd "$BIN" && tar xJf bins.tar.xz)
export CUDA_PATH=${CUDA_PATH:-/usr/local/cuda}
export LD_LIBRARY_PATH=$CUDA_PATH/lib64:${LD_LIBRARY_PATH:-}
step() { echo "== $(date -u +%T) $*" | tee -a "$OUT/log.txt"; }

step machine
{ nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader
  python3 -c 'import torch; print("torch", torch.__version__, "cuda", torch.version.cuda, "cudnn", torch.backends.cudnn.version())'
  nproc; } > "$OUT/machine.txt" 2>&1

step "selftest (memory conformance on CUDA, tol 1e-4)"
timeout 240 "$BIN/fpmem" selftest --backend cuda > "$OUT/selftest.txt" 2>&1; echo "rc=$?" >> "$OUT/selftest.txt"

step "torch reference (memory models)"
timeout 120 python3 benches/torch_reference/memory.py > "$OUT/torch_memory.jsonl" 2> "$OUT/torch_memory.err"

step "criterion memory bench (cuda group)"
timeout 260 "$BIN/memory-bench" --bench cuda --warm-up-time 1 --measurement-time 3 --noplot > "$OUT/criterion.txt" 2>&1

step "learning-step benchmarks"
for m in fb-gru fb-s4d fb-transformer fb-stack hilp-stack td3-gru; do
  w=32,64; [ "$m" = fb-stack ] || [ "$m" = hilp-stack ] && w=4
  timeout 120 "$BIN/fpmem" bench update --backend cuda --agent "$m" --window "$w" --warmup 3 --steps 10 >> "$OUT/bench_update.jsonl" 2>> "$OUT/bench_update.err"
done
step done
