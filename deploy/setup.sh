#!/usr/bin/env bash
# Installs the system packages dualcam needs (only those missing) and builds what `dualcam up`
# needs first (the command line without the benchmarks, the simulator, calibration and the
# two-host link; the services of the simulated set, the live view and the recorder), saying
# when it can fly; then the tests' tools (Python packages, npm packages, Betaflight's SITL).
# Idempotent: a second run installs nothing and only rebuilds what changed.
# Usage: deploy/setup.sh [--all | --no-build]
#   --all       also build every other command and service (deploy/test.sh does it too)
#   --no-build  build nothing (deploy/test.sh, which builds everything itself)
set -euo pipefail

mode=${1:-}
case "$mode" in
  "" | --all | --no-build) ;;
  *)
    echo "setup.sh: unknown argument '$mode'; use --all (build everything) or --no-build" >&2
    exit 2
    ;;
esac
if [ $# -gt 1 ]; then
  echo "setup.sh: one argument at most (got '$*'): --all or --no-build" >&2
  exit 2
fi

# linux-libc-dev: the kernel headers (videodev2.h) the v4l crate binds to
packages=(libopencv-dev clang libclang-dev libudev-dev pkg-config fonts-dejavu-core python3 python3-venv tmux gcc make libc6-dev linux-libc-dev)

missing=()
for p in "${packages[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done

if [ "${#missing[@]}" -gt 0 ]; then
  echo "setup: installing missing system packages: ${missing[*]}"
  if [ "$(id -u)" -eq 0 ]; then
    sudo_cmd=()
  elif command -v sudo >/dev/null 2>&1; then
    sudo_cmd=(sudo)
  else
    echo "setup: need root or sudo to install ${missing[*]}; install them and re-run" >&2
    exit 1
  fi
  export DEBIAN_FRONTEND=noninteractive
  "${sudo_cmd[@]}" apt-get update -q
  "${sudo_cmd[@]}" apt-get install -y -q --no-install-recommends "${missing[@]}"
else
  echo "setup: system packages present: ${packages[*]}"
fi

cd "$(dirname "$0")/.."
if ! command -v cargo >/dev/null 2>&1; then
  echo "setup: cargo not found; install Rust (https://rustup.rs) and re-run" >&2
  exit 1
fi
start=$(date +%s)
if [ "$mode" = "" ]; then
  echo "setup: building what dualcam up needs first"
  if target/release/dualcam bench --help >/dev/null 2>&1; then
    # a full command line is there (deploy/test.sh or --all built it): kept full, not
    # replaced by the lean one
    cargo build --release -p dualcam --bin dualcam
  else
    cargo build --release --no-default-features -p dualcam --bin dualcam
  fi
  cargo build --release -p dualcam-transmitter -p dualcam-controller -p dualcam-estimator \
    -p dualcam-tracker -p dualcam-camera -p dualcam-plant -p dualcam-viewer -p dualcam-record --bins
  echo "setup: dualcam up can fly the simulated set now ($(( $(date +%s) - start )) s since the build began): target/release/dualcam up"
fi

# the Python side of the tests: the `mcap` package from PyPI reads our recordings,
# `pymavlink` our MAVLink stream and `eclipse-zenoh` (Zenoh's own binding, the version of
# our Zenoh) plays a peer of the bridge that breaks its rules, as any other user's tools
# would (a virtual environment of the repository's own, target/pyenv)
pyenv=target/pyenv
# and the repository's own `dualcam` package (python/, editable) with iceoryx2's binding, on
# which a controller written in Python runs (docs/python.md)
if ! "$pyenv/bin/python" -c 'import mcap, pymavlink, zenoh, iceoryx2, dualcam.controller' >/dev/null 2>&1; then
  echo "setup: installing the mcap, pymavlink, eclipse-zenoh, iceoryx2 and dualcam Python packages into $pyenv"
  mkdir -p target
  "$pyenv/bin/python" -m pip --version >/dev/null 2>&1 || python3 -m venv --clear "$pyenv"
  "$pyenv/bin/python" -m pip install -q 'mcap>=1.1,<2' 'pymavlink>=2.4.40,<3' 'eclipse-zenoh>=1.10,<1.11' 'iceoryx2==0.10.0'
  "$pyenv/bin/python" -m pip install -q -e python/
else
  echo "setup: $pyenv has the mcap, pymavlink, eclipse-zenoh, iceoryx2 and dualcam Python packages"
fi

# the older Foxglove WebSocket client (`@foxglove/ws-protocol`, the protocol
# `foxglove.websocket.v1` that older Lichtblick releases speak) for the live view's test, with
# Node and npm from Debian when this machine has none (target/npm)
if ! command -v node >/dev/null 2>&1 || ! command -v npm >/dev/null 2>&1; then
  echo "setup: installing nodejs and npm"
  if [ "$(id -u)" -eq 0 ]; then sudo_cmd=(); else sudo_cmd=(sudo); fi
  export DEBIAN_FRONTEND=noninteractive
  "${sudo_cmd[@]}" apt-get install -y -q --no-install-recommends nodejs npm
fi
npmdir=target/npm
if [ -f "$npmdir/node_modules/@foxglove/ws-protocol/package.json" ] && [ -f "$npmdir/node_modules/ws/package.json" ]; then
  echo "setup: $npmdir has @foxglove/ws-protocol and ws"
else
  echo "setup: installing @foxglove/ws-protocol 0.8 and ws 8 into $npmdir"
  mkdir -p "$npmdir"
  npm install --prefix "$npmdir" --no-audit --no-fund --silent '@foxglove/ws-protocol@0.8.0' 'ws@8'
fi

# Betaflight's own firmware, built for Linux (its SITL), for the firmware-in-the-loop set
deploy/betaflight.sh

if [ "$mode" = --all ]; then
  echo "setup: building every other command and service"
  cargo build --release --workspace --bins
  echo "setup: everything is built ($(( $(date +%s) - start )) s since the build began)"
elif [ "$mode" = "" ]; then
  echo "setup: the other commands and services (benchmarks, simulator, calibration, firmware in the loop, the pan/tilt head, two hosts) are built by deploy/setup.sh --all or deploy/test.sh"
fi
