# Sourced by the device-call scripts of this folder: $BIN (default .cuda-bin, the stripped CUDA
# binaries, unpacked from bins.tar.xz if needed), $OUT (created), the CUDA library path, and
# `log` (a timestamped line on stdout and in $OUT/log.txt).
set -u
BIN=${BIN:-.cuda-bin}
OUT=${OUT:-out}
mkdir -p "$OUT"
[ -f "$BIN/fpmem" ] || (cd "$BIN" && tar xJf bins.tar.xz)
export CUDA_PATH=${CUDA_PATH:-/usr/local/cuda}
export LD_LIBRARY_PATH=$PWD/.mujoco/lib:$CUDA_PATH/lib64:${LD_LIBRARY_PATH:-}
log() { echo "== $(date -u +%T) $*" | tee -a "$OUT/log.txt"; }
