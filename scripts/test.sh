#!/usr/bin/env bash
# Runs fpmem's whole test suite (unit, integration and doc tests, the MuJoCo tests included) on a
# fresh machine; everything it needs comes from the package registries: scripts/setup-mujoco.sh
# installs MuJoCo 3.17.0 and the dm_control model files from PyPI into .mujoco/ (idempotent),
# scripts/setup-vulkan.sh Mesa's CPU Vulkan driver from Debian's packages, on which the fused
# GPU kernels are tested through Burn's WGPU backend (feature `wgpu`).
# CI (.ci/run) calls exactly this script.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup-mujoco.sh
bash scripts/setup-vulkan.sh
cargo test --no-fail-fast --features mujoco,wgpu "$@"
