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
else
  exec unshare -rn -- bash -c "$inner" isolated "$@"
fi
