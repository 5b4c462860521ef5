#!/usr/bin/env bash
# Run a command on a second "host": a network namespace of its own, joined to the current one
# by a veth pair, so DDS between the two crosses a real (virtual) Ethernet link, discovery
# included, as between two machines. Run it inside launch_scripts/isolated.sh: both ends are
# private namespaces and the link's addresses exist only inside them.
#   launch_scripts/second_host.sh [--link N] [--loss PCT] CMD [ARGS...]
# Host A (the calling namespace) gets 10.233.N.1/24 on knrN-a, host B (CMD's) 10.233.N.2/24 on
# knrN-b and its own loopback; multicast is on and B routes 224.0.0.0/4 over the link.
# --loss PCT drops PCT % of the UDP datagrams each way at B's end (iptables `statistic`).
# CMD keeps this script's process id, so a signal to it reaches CMD; the link goes with it.
set -euo pipefail
link=0
loss=0
while [ $# -gt 0 ]; do
  case "$1" in
    --link) link=$2; shift 2 ;;
    --loss) loss=$2; shift 2 ;;
    --) shift; break ;;
    *) break ;;
  esac
done
if [ $# -eq 0 ]; then
  echo "usage: $0 [--link N] [--loss PCT] CMD [ARGS...]" >&2
  exit 2
fi
if [ "${KNR_ISOLATED:-}" != 1 ]; then
  echo "second_host.sh: run it inside launch_scripts/isolated.sh (the link must join two private namespaces)" >&2
  exit 2
fi
case "$link" in (*[!0-9]*|'') echo "second_host.sh: --link must be 0-255" >&2; exit 2 ;; esac
[ "$link" -le 255 ] || { echo "second_host.sh: --link must be 0-255" >&2; exit 2; }
a="knr${link}-a"
b="knr${link}-b"
net="10.233.${link}"
probability=$(python3 -c "import sys; p=float(sys.argv[1]); assert 0 <= p < 100; print(p/100)" "$loss") || {
  echo "second_host.sh: --loss must be a percentage in [0, 100), is $loss" >&2
  exit 2
}
me=$$
here=$(readlink /proc/self/ns/net)
# host A's end, made from this namespace once this process has moved into host B's
(
  for _ in $(seq 500); do
    [ "$(readlink "/proc/$me/ns/net" 2>/dev/null)" != "$here" ] && break
    sleep 0.01
  done
  ip link add "$a" type veth peer name "$b" netns "$me"
  ip addr add "$net.1/24" dev "$a"
  ip link set "$a" multicast on
  ip link set "$a" up
) &
inner='set -e
a=$1 b=$2 net=$3 probability=$4; shift 4
for _ in $(seq 500); do ip link show "$b" >/dev/null 2>&1 && break; sleep 0.01; done
ip link show "$b" >/dev/null
ip link set lo up
ip addr add "$net.2/24" dev "$b"
ip link set "$b" multicast on
ip link set "$b" up
ip route add 224.0.0.0/4 dev "$b"
if [ "$probability" != 0.0 ]; then
  for dir in "INPUT -i" "OUTPUT -o"; do
    iptables -A ${dir%% *} ${dir#* } "$b" -p udp -m statistic --mode random --probability "$probability" -j DROP
  done
fi
# wait for the A end to be up (it is addressed before it goes up) before discovery starts
for _ in $(seq 500); do ip link show "$b" | grep -q LOWER_UP && break; sleep 0.01; done
ip link show "$b" | grep -q LOWER_UP
export KNR_SECOND_HOST="$net.2"
exec "$@"'
exec unshare -n -- bash -c "$inner" second_host "$a" "$b" "$net" "$probability" "$@"
