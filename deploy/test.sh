#!/usr/bin/env bash
# The test command: installs what is missing, builds every binary (the integration tests
# start them), then runs every test. One profile (release) for both, so nothing builds twice.
set -euo pipefail
cd "$(dirname "$0")/.."
deploy/setup.sh --no-build
cargo build --release --workspace --bins
cargo test --release --workspace "$@"
