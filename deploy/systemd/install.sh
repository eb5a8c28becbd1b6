#!/usr/bin/env bash
# Installs deploy/systemd/dualcam.service for this checkout: the unit's paths are rewritten to
# where this repository lies, a `dualcam` system user is made (in dialout and video), and
# the run directory is its state directory. Idempotent. Needs root.
# Usage: sudo deploy/systemd/install.sh [MANIFEST]   (default deploy/sim.toml)
set -euo pipefail
repo="$(cd "$(dirname "$0")/../.." && pwd)"
manifest="${1:-deploy/sim.toml}"
if [ "$(id -u)" -ne 0 ]; then
  echo "install.sh: run as root (sudo)" >&2
  exit 1
fi
if [ ! -x "$repo/target/release/dualcam" ]; then
  echo "install.sh: $repo/target/release/dualcam is missing; run deploy/setup.sh first" >&2
  exit 1
fi
if ! id dualcam >/dev/null 2>&1; then
  useradd --system --home-dir /var/lib/dualcam --shell /usr/sbin/nologin dualcam
fi
for g in dialout video; do
  getent group "$g" >/dev/null && usermod -a -G "$g" dualcam
done
sed -e "s#/opt/dualcam/target/release/dualcam up deploy/sim.toml#$repo/target/release/dualcam up $manifest#" \
    -e "s#/opt/dualcam#$repo#g" \
    "$repo/deploy/systemd/dualcam.service" > /etc/systemd/system/dualcam.service
systemd-analyze verify /etc/systemd/system/dualcam.service
systemctl daemon-reload
echo "installed /etc/systemd/system/dualcam.service; start it with: systemctl enable --now dualcam"
