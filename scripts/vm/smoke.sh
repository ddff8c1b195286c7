#!/usr/bin/env bash
# The built-in smoke test of scripts/vm-test.sh, run inside the VM: checks that
# the guest has what evsil's SocketCAN path needs. Prints PASS/FAIL/SKIP per
# check and "smoke: N passed, N failed, N skipped"; exits 1 if any check failed.
set -u
cd "$(dirname "${BASH_SOURCE[0]}")/../.." || exit 2
here=scripts/vm
passed=0 failed=0 skipped=0
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

pass() { echo "PASS $1"; passed=$((passed + 1)); }
fail() { echo "FAIL $1: $2"; failed=$((failed + 1)); }
skip() { echo "SKIP $1: $2"; skipped=$((skipped + 1)); }

# check_link DEV: the vcan interface exists, is a vcan and is up.
check_link() {
  local out
  if ! out=$(ip -details link show "$1" 2>&1); then
    fail "link $1" "$out"
  elif ! grep -q 'vcan' <<<"$out"; then
    fail "link $1" "not a vcan device: $out"
  elif ! grep -q '<[^>]*\bUP\b' <<<"$out"; then
    fail "link $1" "not up: $out"
  else
    pass "link $1 (vcan, up)"
  fi
}

# dump_one DEV FILE SEND_DEV FRAME: start `candump -n 1 DEV`, then send FRAME on
# SEND_DEV until candump has its frame (it may not be bound yet at the first
# send); 5 s at most.
dump_one() {
  local dev=$1 file=$2 send_dev=$3 frame=$4
  timeout 5 candump -L -n 1 "$dev" >"$file" 2>&1 &
  local pid=$!
  for _ in $(seq 50); do
    kill -0 "$pid" 2>/dev/null || break
    cansend "$send_dev" "$frame" 2>>"$file.send" || true
    sleep 0.1
  done
  wait "$pid"
}

check_link vcan0
check_link vcan1

if ! command -v candump >/dev/null || ! command -v cansend >/dev/null; then
  fail "candump receives cansend" "can-utils not installed (apt-get install can-utils)"
elif dump_one vcan0 "$tmp/dump" vcan0 123#DEADBEEF; then
  # candump -L: "(1712345678.123456) vcan0 123#DEADBEEF"
  if grep -qE '^\([0-9]+\.[0-9]{6}\) vcan0 123#DEADBEEF$' "$tmp/dump"; then
    pass "candump -n 1 receives cansend vcan0 123#DEADBEEF"
  else
    fail "candump receives cansend" "unexpected candump output: $(cat "$tmp/dump")"
  fi
else
  fail "candump receives cansend" "no frame within 5 s: $(cat "$tmp/dump" "$tmp/dump.send" 2>/dev/null)"
fi

if ! command -v cangw >/dev/null; then
  skip "cangw vcan0 -> vcan1" "cangw not installed"
elif ! grep -q '^can_gw ' /proc/modules; then
  skip "cangw vcan0 -> vcan1" "can-gw module not loaded"
elif ! out=$(cangw -A -s vcan0 -d vcan1 -e 2>&1); then
  fail "cangw vcan0 -> vcan1" "cangw -A failed: $out"
else
  if dump_one vcan1 "$tmp/gw" vcan0 321#C0FFEE \
    && grep -qE ' vcan1 321#C0FFEE$' "$tmp/gw"; then
    pass "cangw forwards vcan0 321#C0FFEE to vcan1"
  else
    fail "cangw vcan0 -> vcan1" "nothing forwarded: $(cat "$tmp/gw")"
  fi
  cangw -F >/dev/null 2>&1 || true
fi

# The project's UDP tests run in a private network namespace.
if out=$(unshare -rn sh -c 'ip link set lo up && ip -o link show lo' 2>&1) && grep -q 'LOWER_UP' <<<"$out"; then
  pass "user + network namespace (unshare -rn, lo up)"
else
  fail "user + network namespace" "unshare -rn failed: $out"
fi

# The repository must be writable (tests write logs and results there).
probe=".vm-write-probe.$$"
if : >"$probe" 2>/dev/null; then
  rm -f "$probe"
  pass "repository writable"
else
  skip "repository writable" "read-only (--ro-repo?)"
fi

# python-can checks: the repo's venv if it has python-can, else /tmp/venv.
py=""
for cand in .venv/bin/python /tmp/venv/bin/python python3; do
  # find_spec, not import: importing python-can costs seconds under emulation.
  if "$cand" -c 'import importlib.util, sys; sys.exit(importlib.util.find_spec("can") is None)' 2>/dev/null; then
    py=$cand
    break
  fi
done
if [ -z "$py" ]; then
  fail "python-can" "no python with python-can (run scripts/setup.sh to create .venv)"
else
  echo "(python-can checks with $py)"
  while IFS= read -r line; do
    echo "$line"
    case $line in
      PASS*) passed=$((passed + 1)) ;;
      FAIL*) failed=$((failed + 1)) ;;
      SKIP*) skipped=$((skipped + 1)) ;;
    esac
  done < <("$py" "$here/smoke_can.py" vcan0 2>&1 || echo "FAIL python-can checks: $py exited $?")
fi

echo "smoke: $passed passed, $failed failed, $skipped skipped"
[ "$failed" -eq 0 ]
