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

PARTS=${PARTS:-"selftest torch criterion update"}
METHODS=${METHODS:-"fb-gru fb-s4d fb-transformer fb-stack hilp-stack td3-gru"}
has() { case " $PARTS " in *" $1 "*) return 0;; esac; return 1; }

if has selftest; then
step "selftest (memory conformance on CUDA, tol 1e-4)"
timeout 150 "$BIN/fpmem" selftest --backend cuda > "$OUT/selftest.txt" 2>&1; echo "rc=$?" >> "$OUT/selftest.txt"
fi

if has torch; then
step "torch reference (memory models)"
timeout 100 python3 benches/torch_reference/memory.py > "$OUT/torch_memory.jsonl" 2> "$OUT/torch_memory.err"
fi

if has criterion; then
step "criterion memory bench (cuda group)"
timeout 220 "$BIN/memory-bench" --bench cuda --warm-up-time 1 --measurement-time 2 --noplot > "$OUT/criterion.txt" 2>&1
fi

if has update; then
step "learning-step benchmarks: $METHODS"
for m in $METHODS; do
  case "$m" in *-stack) w=4;; fb-gru) w=32,64;; td3-gru) w=32,64;; *) w=64;; esac
  step "bench update $m L=$w"
  timeout 150 "$BIN/fpmem" bench update --backend cuda --agent "$m" --window "$w" --warmup 3 --steps 10 >> "$OUT/bench_update.jsonl" 2>> "$OUT/bench_update.err"
done
fi
step done
