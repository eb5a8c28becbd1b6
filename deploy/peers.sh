#!/usr/bin/env bash
# Installs what `dualcam bench peers` needs to run the pipeline on dora-rs as well: the dora
# CLI (PyPI `dora-rs-cli` 1.1.0, into target/dora-pyenv) and the five dora nodes
# (tools/peers-dora, outside the workspace, built into target/release/dualcam-peers-dora).
# The rest of dualcam never needs these; deploy/setup.sh and the tests do not build them.
# Idempotent: a second run installs nothing and only rebuilds what changed.
# Usage: deploy/peers.sh   (after deploy/setup.sh --all)
set -euo pipefail
cd "$(dirname "$0")/.."

venv=target/dora-pyenv
if "$venv/bin/dora" --version 2>/dev/null | grep -q '^dora-cli 1\.1\.'; then
  echo "peers: $venv has $("$venv/bin/dora" --version)"
else
  echo "peers: installing dora-rs-cli 1.1.0 from PyPI into $venv"
  mkdir -p target
  [ -x "$venv/bin/pip" ] || python3 -m venv "$venv"
  "$venv/bin/pip" install -q 'dora-rs-cli==1.1.0'
fi

# dora-node-api 1.1 needs Rust 1.95 or newer
need=1.95
have=$(rustc --version | awk '{print $2}')
if [ "$(printf '%s\n%s\n' "$need" "$have" | sort -V | head -1)" != "$need" ]; then
  echo "peers: rustc $have is older than $need, which dora-node-api 1.1 needs; run \`rustup update\`" >&2
  exit 1
fi

echo "peers: building the dora nodes (tools/peers-dora; the first build takes a few minutes)"
CARGO_TARGET_DIR="$PWD/target" cargo build --release --locked --manifest-path tools/peers-dora/Cargo.toml
echo "peers: ready; run: target/release/dualcam bench peers --out docs/bench-peers"
