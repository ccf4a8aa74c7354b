#!/usr/bin/env bash
# Runs fpmem's whole test suite (unit, integration and doc tests) on a fresh machine; everything
# it needs comes from the package registries. CI (.ci/run) calls exactly this script.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo test --no-fail-fast "$@"
