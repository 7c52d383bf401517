#!/usr/bin/env bash
# The whole test suite (after .ci/setup.sh). Benches are compiled, not timed.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo test --all-features --benches --no-run --quiet
cargo test --all-features
