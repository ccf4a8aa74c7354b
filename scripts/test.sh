#!/usr/bin/env bash
# Runs fpmem's whole test suite (unit, integration and doc tests, the MuJoCo tests included) on a
# fresh machine; everything it needs comes from the package registries: scripts/setup-mujoco.sh
# installs MuJoCo 3.17.0 and the dm_control model files from PyPI into .mujoco/ (idempotent).
# CI (.ci/run) calls exactly this script.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup-mujoco.sh
cargo test --no-fail-fast --features mujoco "$@"
