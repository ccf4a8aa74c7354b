#!/usr/bin/env bash
# Makes a Vulkan device available for the `wgpu` feature's tests (tests/gru_kernel.rs): on a
# machine without a GPU that is Mesa's CPU rasteriser llvmpipe, Debian's package
# mesa-vulkan-drivers (idempotent; needs root or sudo for apt-get).
set -euo pipefail
if ls /usr/share/vulkan/icd.d/lvp_icd.*.json >/dev/null 2>&1; then
  exit 0
fi
SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq mesa-vulkan-drivers >/dev/null
ls /usr/share/vulkan/icd.d/*.json
