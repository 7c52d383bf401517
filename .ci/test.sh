#!/usr/bin/env bash
# The whole test suite (after .ci/setup.sh). Benches are not built here: `cargo clippy
# --all-targets` (in .ci/run) type-checks them, and `cargo bench` times them.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo test --all-features
