#!/usr/bin/env bash
# The two-host set on one machine: makes the two network namespaces (netns.sh), starts the
# vehicle's part (`dualcam up MANIFEST --host vehicle`) in one and the ground's in the other,
# optionally cuts the link between them for a while, and at the end stops both and prints
# both summaries. Needs root.
#
# Usage:
#   deploy/two-host/run.sh [--duration S] [--cut-at S --cut-for S] [--manifest M]
#                          [--runs DIR] [--prefix P] [--keep]
#     --duration S   the ground's run, s (default 30); the vehicle is stopped after it
#     --cut-at S     cut the link S s after the ground's set is up, for --cut-for s (default 2)
#     --manifest M   default deploy/two-host/sim.toml
#     --runs DIR     the run directories go to DIR/ground and DIR/vehicle (default runs/two-host)
#     --keep         leave the namespaces up at the end (netns.sh down removes them)
# Exit status: the ground's `dualcam up`'s (0 when its set ran to the end without failing).
set -euo pipefail

here=$(cd "$(dirname "$0")" && pwd)
repo=$(cd "$here/../.." && pwd)
duration=30
cut_at=""
cut_for=2
manifest=deploy/two-host/sim.toml
runs=runs/two-host
prefix=dualcam
keep=0
while [ $# -gt 0 ]; do
  case "$1" in
    --duration) duration=$2; shift 2 ;;
    --cut-at) cut_at=$2; shift 2 ;;
    --cut-for) cut_for=$2; shift 2 ;;
    --manifest) manifest=$2; shift 2 ;;
    --runs) runs=$2; shift 2 ;;
    --prefix) prefix=$2; shift 2 ;;
    --keep) keep=1; shift ;;
    *) echo "run.sh: unknown argument '$1' (see the usage at the top of $0)" >&2; exit 2 ;;
  esac
done
num='^[0-9]+([.][0-9]+)?$'
for v in "$duration" "$cut_for" ${cut_at:+"$cut_at"}; do
  [[ "$v" =~ $num ]] || { echo "run.sh: '$v' is not a number of seconds" >&2; exit 2; }
done
if [ "$(id -u)" != 0 ]; then
  echo "run.sh: network namespaces need root (run it with sudo)" >&2
  exit 1
fi
cd "$repo"
dualcam=${DUALCAM:-$repo/target/release/dualcam}
if ! "$dualcam" keys --help >/dev/null 2>&1; then
  echo "run.sh: $dualcam is missing or lacks \`keys\` (the first, lean build): build everything with deploy/setup.sh --all" >&2
  exit 1
fi
# the bridges' keys (mutual TLS): made once, kept in keys/ (a CA and one directory a host)
for h in ground vehicle; do
  if [ ! -f "keys/$h/host.pem" ]; then
    [ -f keys/ca.pem ] || "$dualcam" keys init keys >/dev/null
    "$dualcam" keys host "$h" --dir keys >/dev/null
    echo "made the keys of $h in keys/$h"
  fi
done
"$dualcam" up "$manifest" --host ground --dry-run >/dev/null
"$dualcam" up "$manifest" --host vehicle --dry-run >/dev/null

"$here/netns.sh" up --prefix "$prefix" >/dev/null
mkdir -p "$runs/ground" "$runs/vehicle"
rm -f "$runs/ground/latest" "$runs/vehicle/latest"
vpid=""
gpid=""
finish() {
  for p in $gpid $vpid; do kill -TERM "$p" 2>/dev/null || true; done
  for p in $gpid $vpid; do wait "$p" 2>/dev/null || true; done
  "$here/netns.sh" restore --prefix "$prefix" >/dev/null 2>&1 || true
  [ "$keep" = 1 ] || "$here/netns.sh" down --prefix "$prefix" >/dev/null 2>&1 || true
}
trap finish EXIT
trap 'exit 130' INT TERM

# the vehicle first: its bridge listens, the ground's connects (and retries until it can)
"$here/netns.sh" exec vehicle --prefix "$prefix" -- \
  "$dualcam" up "$manifest" --host vehicle --runs "$runs/vehicle" \
  >"$runs/vehicle.out" 2>&1 &
vpid=$!
"$here/netns.sh" exec ground --prefix "$prefix" -- \
  "$dualcam" up "$manifest" --host ground --runs "$runs/ground" --duration "$duration" \
  >"$runs/ground.out" 2>&1 &
gpid=$!
echo "vehicle: pid $vpid, output $runs/vehicle.out; ground: pid $gpid, output $runs/ground.out"

if [ -n "$cut_at" ]; then
  # the cut is timed from the ground's set being up (its events say when)
  for _ in $(seq 1 600); do
    d=$(cat "$runs/ground/latest" 2>/dev/null || true)
    if [ -n "$d" ] && grep -q '"set_ready"' "$d/events.log" 2>/dev/null; then break; fi
    kill -0 "$gpid" 2>/dev/null || break
    sleep 0.1
  done
  sleep "$cut_at"
  "$here/netns.sh" cut --prefix "$prefix" >/dev/null
  echo "link cut at $(date +%T.%N | cut -c1-12) for $cut_for s"
  sleep "$cut_for"
  "$here/netns.sh" restore --prefix "$prefix" >/dev/null
  echo "link restored at $(date +%T.%N | cut -c1-12)"
fi
rc=0
wait "$gpid" || rc=$?
gpid=""
kill -TERM "$vpid" 2>/dev/null || true
wait "$vpid" || true
vpid=""
echo "=== ground ($runs/ground.out) ==="
sed -n '/--- summary ---/,$p' "$runs/ground.out"
echo "=== vehicle ($runs/vehicle.out) ==="
sed -n '/--- summary ---/,$p' "$runs/vehicle.out"
exit "$rc"
