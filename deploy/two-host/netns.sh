#!/usr/bin/env bash
# Two "hosts" on this machine: network namespaces <prefix>-ground and <prefix>-vehicle joined
# by a veth pair, 10.213.0.1/24 (ground) and 10.213.0.2/24 (vehicle), nothing else reachable
# from either. The two-host tests and the two-host set (issue 20) run their halves in them.
#
# With --stranger, a third namespace <prefix>-stranger (10.213.1.1) reaches the vehicle (its
# side 10.213.1.2, and 10.213.0.2 through it): another machine on the vehicle's network,
# which the link's security must keep out (issue 42).
#
# Usage (as root):
#   deploy/two-host/netns.sh up     [--prefix P] [--delay MS] [--loss PCT] [--stranger]
#   deploy/two-host/netns.sh cut    [--prefix P]     # the link goes down on both ends
#   deploy/two-host/netns.sh restore [--prefix P]
#   deploy/two-host/netns.sh status [--prefix P]
#   deploy/two-host/netns.sh down   [--prefix P]
#   deploy/two-host/netns.sh exec   ground|vehicle|stranger [--prefix P] -- COMMAND...
# `up` is idempotent (an existing pair is checked, not made again); `down` removes both
# namespaces and with them the veth pair.
set -euo pipefail

cmd=${1:-}
[ -n "$cmd" ] && shift
prefix=dualcam
delay=""
loss=""
side=""
stranger=0
if [ "$cmd" = exec ]; then
  side=${1:-}
  [ -n "$side" ] && shift
fi
while [ $# -gt 0 ]; do
  case "$1" in
    --prefix) prefix=$2; shift 2 ;;
    --delay) delay=$2; shift 2 ;;
    --loss) loss=$2; shift 2 ;;
    --stranger) stranger=1; shift ;;
    --) shift; break ;;
    *) echo "netns: unknown argument '$1' (see the usage at the top of $0)" >&2; exit 2 ;;
  esac
done

if ! [[ "$prefix" =~ ^[a-z0-9][a-z0-9-]{0,9}$ ]]; then
  echo "netns: --prefix '$prefix': use 1-10 of [a-z0-9-] (it names the interfaces too)" >&2
  exit 2
fi
ground="$prefix-ground"
vehicle="$prefix-vehicle"
gif="${prefix}-g"
vif="${prefix}-v"
strange="$prefix-stranger"
sif="${prefix}-s"
svif="${prefix}-sv"

need_root() {
  if [ "$(id -u)" -ne 0 ]; then
    echo "netns: needs root (network namespaces); run it with sudo" >&2
    exit 1
  fi
}

exists() { ip netns list | awk '{print $1}' | grep -qx "$1"; }

# veth NS_A IF_A ADDR_A NS_B IF_B ADDR_B: a veth pair joining two namespaces, each end
# addressed (/24) and up
veth() {
  ip link add "$2" type veth peer name "$5"
  ip link set "$2" netns "$1"
  ip link set "$5" netns "$4"
  ip -n "$1" addr add "$3/24" dev "$2"
  ip -n "$4" addr add "$6/24" dev "$5"
  ip -n "$1" link set "$2" up
  ip -n "$4" link set "$5" up
}

case "$cmd" in
  up)
    need_root
    if exists "$ground" && exists "$vehicle"; then
      echo "netns: $ground and $vehicle exist"
    else
      exists "$ground" && ip netns del "$ground"
      exists "$vehicle" && ip netns del "$vehicle"
      if ! ip netns add "$ground" 2>/tmp/netns-err.$$; then
        echo "netns: cannot make a network namespace here: $(cat /tmp/netns-err.$$)" >&2
        rm -f /tmp/netns-err.$$
        exit 1
      fi
      rm -f /tmp/netns-err.$$
      ip netns add "$vehicle"
      for ns in "$ground" "$vehicle"; do ip -n "$ns" link set lo up; done
      veth "$ground" "$gif" 10.213.0.1 "$vehicle" "$vif" 10.213.0.2
      echo "netns: $ground (10.213.0.1, $gif) and $vehicle (10.213.0.2, $vif) are up"
    fi
    if [ "$stranger" = 1 ]; then
      if exists "$strange"; then
        echo "netns: $strange exists"
      else
        ip netns add "$strange"
        ip -n "$strange" link set lo up
        veth "$strange" "$sif" 10.213.1.1 "$vehicle" "$svif" 10.213.1.2
        # the vehicle's address on the pair is reached through its side of this one
        ip -n "$strange" route add 10.213.0.0/24 via 10.213.1.2
        echo "netns: $strange (10.213.1.1, $sif) reaches $vehicle (10.213.1.2, 10.213.0.2)"
      fi
    fi
    if [ -n "$delay$loss" ]; then
      spec=""
      [ -n "$delay" ] && spec="$spec delay ${delay}ms"
      [ -n "$loss" ] && spec="$spec loss ${loss}%"
      for pair in "$ground:$gif" "$vehicle:$vif"; do
        # shellcheck disable=SC2086
        if ! ip netns exec "${pair%%:*}" tc qdisc replace dev "${pair#*:}" root netem $spec 2>/tmp/netns-err.$$; then
          echo "netns: tc netem is not available here ($(cat /tmp/netns-err.$$)); the link has no added delay or loss" >&2
          rm -f /tmp/netns-err.$$
          exit 3
        fi
      done
      rm -f /tmp/netns-err.$$
      echo "netns: netem$spec on both ends"
    fi
    ;;
  cut|restore)
    need_root
    state=down
    [ "$cmd" = restore ] && state=up
    ip -n "$ground" link set "$gif" "$state"
    ip -n "$vehicle" link set "$vif" "$state"
    echo "netns: the link is $state"
    ;;
  status)
    for ns in "$ground" "$vehicle"; do
      if exists "$ns"; then
        echo "$ns: $(ip -n "$ns" -br addr show | grep -v '^lo' | tr -s ' ')"
      else
        echo "$ns: absent"
      fi
    done
    ;;
  down)
    need_root
    for ns in "$ground" "$vehicle" "$strange"; do
      if exists "$ns"; then ip netns del "$ns"; fi
    done
    echo "netns: $ground and $vehicle removed"
    ;;
  exec)
    need_root
    case "$side" in
      ground) ns=$ground ;;
      vehicle) ns=$vehicle ;;
      stranger) ns=$strange ;;
      *) echo "netns: exec ground|vehicle|stranger -- COMMAND (got '$side')" >&2; exit 2 ;;
    esac
    [ $# -gt 0 ] || { echo "netns: exec $side needs a command after --" >&2; exit 2; }
    exec ip netns exec "$ns" "$@"
    ;;
  *)
    echo "netns: up|cut|restore|status|down|exec (see the usage at the top of $0)" >&2
    exit 2
    ;;
esac
