#!/usr/bin/env bash
# Runs inside the virtme-ng guest as root (started by scripts/vm-test.sh):
# loads the CAN modules, brings up vcan0 and vcan1, replays the caller's
# environment and runs the command from the repository. Usage: guest.sh RUN_DIR
# where RUN_DIR (writable, shared with the host) holds `env` and `cmd`; the
# command's status is written to RUN_DIR/status for the host to read.
set -u
run=$1
# virtme-ng sends the guest's stderr to the console log; keep the command's
# stderr in its live output instead.
exec 2>&1
PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin

say() { echo "vm-test(guest): $*"; }
finish() {
  echo "$1" >"$run/status.tmp" && mv -f "$run/status.tmp" "$run/status"
  exit "$1"
}

# Its modification time (set by the host's file system) marks "booted".
: >"$run/started" || { say "cannot write the run folder $run"; exit 125; }

if ! modprobe -a can can_raw vcan; then
  say "SETUP FAILED: modprobe can can_raw vcan (kernel $(uname -r) lacks CAN modules?)"
  finish 125
fi
# Optional: cangw needs can-gw, some tools use the broadcast manager.
gw=no
modprobe can_gw 2>/dev/null && gw=yes
modprobe can_bcm 2>/dev/null || true
for dev in vcan0 vcan1; do
  if ! { ip link add dev "$dev" type vcan && ip link set "$dev" up; }; then
    say "SETUP FAILED: could not create $dev"
    finish 125
  fi
done
read -r uptime _ </proc/uptime
say "ready after ${uptime} s of guest uptime: kernel $(uname -r), vcan0 vcan1 up, can-gw $gw"

# The caller's environment (PATH, VIRTUAL_ENV, CI, ...); a variable that
# cannot be set here (read-only in bash) is skipped, not fatal.
# shellcheck disable=SC1091
. "$run/env" 2>/dev/null
# shellcheck disable=SC1091
. "$run/cmd"
cd "${EVSIL_VM_REPO:-/}" || { say "repository ${EVSIL_VM_REPO:-?} is not visible in the guest"; finish 125; }
"${CMD[@]}"
finish $?
