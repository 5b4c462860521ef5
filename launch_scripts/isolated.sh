#!/usr/bin/env bash
# Run a command in a private network namespace that has only loopback, with multicast enabled
# and a 224.0.0.0/4 route on lo, so DDS discovery works and no packet can leave the machine.
#   launch_scripts/isolated.sh CMD [ARGS...]
# As root this uses `unshare -n`; as a normal user `unshare -rn` (a user namespace maps you to
# root inside it). Nested calls (KNR_ISOLATED=1 already set) just run the command.
set -euo pipefail
if [ $# -eq 0 ]; then
  echo "usage: $0 CMD [ARGS...]" >&2
  exit 2
fi
if [ "${KNR_ISOLATED:-}" = 1 ]; then
  exec "$@"
fi
inner='set -e
ip link set lo up
ip link set lo multicast on
ip route add 224.0.0.0/4 dev lo
export KNR_ISOLATED=1
exec "$@"'
if [ "$(id -u)" = 0 ]; then
  exec unshare -n -- bash -c "$inner" isolated "$@"
fi
# a normal user needs an unprivileged user namespace; where they are restricted (Ubuntu 24.04's
# AppArmor default, kernel.apparmor_restrict_unprivileged_userns=1, or user.max_user_namespaces
# = 0) say so in one line and name the two ways on, instead of unshare's own error
if ! unshare -rn -- true 2>/dev/null; then
  echo "isolated.sh: unprivileged user namespaces are restricted on this machine (Ubuntu 24.04's AppArmor default); either allow them (sudo sysctl -w kernel.apparmor_restrict_unprivileged_userns=0) or run this as root, or run the command without isolated.sh, e.g. ./target/release/knr demo, on the host network (DDS then reaches your LAN; set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST to stay on this host)" >&2
  exit 1
fi
exec unshare -rn -- bash -c "$inner" isolated "$@"
