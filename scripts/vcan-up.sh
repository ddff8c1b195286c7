#!/usr/bin/env bash
# Creates virtual CAN interfaces and brings them up, on a Linux host whose
# kernel has CAN (the vcan module). Idempotent: existing interfaces are left
# as they are, only brought up.
#
#   sudo scripts/vcan-up.sh            # vcan0
#   sudo scripts/vcan-up.sh vcan0 vcan1
#
# Then: evsil dump --bus socketcan:vcan0
set -euo pipefail

me=$(basename "$0")
if [ "${1:-}" = "-h" ] || [ "${1:-}" = "--help" ]; then
  sed -n '2,9p' "$0" | sed 's/^# \{0,1\}//'
  exit 0
fi
ifaces=("$@")
[ ${#ifaces[@]} -gt 0 ] || ifaces=(vcan0)

for i in "${ifaces[@]}"; do
  if ! [[ "$i" =~ ^[A-Za-z0-9_.-]{1,15}$ ]]; then
    echo "$me: \"$i\" is not an interface name (1 to 15 letters, digits, _ . -)" >&2
    exit 2
  fi
done

if [ "$(id -u)" -ne 0 ]; then
  echo "$me: needs root to load the vcan module and create interfaces: sudo $0 ${ifaces[*]}" >&2
  exit 2
fi
if ! command -v ip >/dev/null 2>&1; then
  echo "$me: ip (iproute2) is not installed" >&2
  exit 2
fi

if [ ! -d /sys/module/vcan ]; then
  if ! modprobe vcan 2>/dev/null; then
    echo "$me: cannot load the vcan module: this kernel has no virtual CAN (CONFIG_CAN_VCAN)." >&2
    echo "$me: use --bus udp instead, or run inside scripts/vm-test.sh" >&2
    exit 2
  fi
fi

for i in "${ifaces[@]}"; do
  if ip link show "$i" >/dev/null 2>&1; then
    if ! ip -details link show "$i" | grep -qw vcan; then
      echo "$me: $i exists and is not a vcan interface; only bringing it up"
    fi
  else
    ip link add dev "$i" type vcan
  fi
  ip link set "$i" up
  echo "$me: $i is up"
done
