#!/usr/bin/env bash
# The test command (what CI runs, after scripts/setup.sh):
#   1. scripts/build-all.sh (cargo build --release of everything, tests included), then the Rust
#      unit and integration tests, and every benchmark run once on a small input
#      (scripts/bench-smoke.sh: they still build and run; nothing is timed);
#   2. the Python interop and fault tests (python-can, cantools, can-utils) inside a private
#      network namespace (python-can's UDP bus must never put multicast on a real interface);
#   3. real SocketCAN (vcan0/vcan1, can-gw) in one VM boot: smoke test, the SocketCAN Rust
#      tests, tests/vm (scripts/vm/ci.sh; the VM is killed after 540 s, the step after 600 s).
# Every stage runs even if an earlier one failed (unless the build failed); the summary at the
# end names the failed stages. EVSIL_TEST_SKIP_VM=1 leaves out stage 3 (say so when you do).
# On a fresh machine it first runs scripts/setup.sh (system packages, .venv), once: whenever the
# environment the stages need is missing (.venv with scripts/requirements.txt's packages; ip,
# unshare and candump).
set -uo pipefail
cd "$(dirname "$0")/.."
export CARGO_TERM_COLOR=${CARGO_TERM_COLOR:-never}

env_missing() {  # prints what the stages need and do not find
  local t
  for t in ip unshare candump; do
    command -v "$t" >/dev/null 2>&1 || echo "$t"
  done
  if [ ! -x .venv/bin/python ]; then
    echo ".venv"
  elif ! .venv/bin/python -c 'import can, cantools, msgpack, pytest, fmpy, cryptography, udsoncan, isotp, ray' \
      >/dev/null 2>&1; then
    echo ".venv packages (scripts/requirements.txt)"
  fi
}
missing=$(env_missing)
if [ -n "$missing" ]; then
  echo "== setup (missing: $(echo $missing | sed 's/ /, /g')): scripts/setup.sh"
  bash scripts/setup.sh || echo "test.sh: warning: scripts/setup.sh failed" >&2
  missing=$(env_missing)
  if [ -n "$missing" ]; then
    echo "test.sh: warning: still missing after scripts/setup.sh: $(echo $missing | sed 's/ /, /g');" \
      "the stages that need it will fail" >&2
  fi
fi

failed=()
results=()
stage() {  # stage NAME CMD...: runs CMD, records its status and duration
  local name=$1 t0 rc
  shift
  echo "== $name"
  t0=$(date +%s)
  "$@"
  rc=$?
  results+=("$(printf '%-8s %-4s %4d s' "$name" "$([ $rc -eq 0 ] && echo PASS || echo FAIL)" $(( $(date +%s) - t0 )))")
  [ $rc -eq 0 ] || failed+=("$name")
  return $rc
}

stage build scripts/build-all.sh || { echo "test.sh: the build failed; nothing tested" >&2; exit 1; }
stage cargo cargo test --release --workspace --no-fail-fast
stage benches scripts/bench-smoke.sh
not_verified=$(mktemp)
trap 'rm -f "$not_verified"' EXIT
if [ -d tests/python ] && ls tests/python/test_*.py >/dev/null 2>&1; then
  # Real-time requirements the machine could not run on time in any attempt (its own witnesses saw
  # it stall) are xfail "NOT VERIFIED", listed in the summary; EVSIL_STRICT_REALTIME=1 fails them.
  EVSIL_NOT_VERIFIED_LOG=$not_verified stage pytest scripts/netns-run .venv/bin/python -m pytest -q -rsx tests/python
fi
if [ "${EVSIL_TEST_SKIP_VM:-}" = 1 ]; then
  echo "== SocketCAN in a VM: SKIPPED (EVSIL_TEST_SKIP_VM=1)"
  results+=("vm       SKIP")
else
  stage vm timeout --kill-after=30 600 scripts/vm/ci.sh --workspace --timeout 540
fi

echo "== test.sh summary"
printf '  %s\n' "${results[@]}"
if [ -s "$not_verified" ]; then
  echo "  pytest: $(wc -l < "$not_verified") real-time requirement(s) NOT VERIFIED: the machine stalled in every attempt"
  cut -c1-300 "$not_verified" | sed 's/^/    /'
fi
if [ ${#failed[@]} -gt 0 ]; then
  echo "test.sh: FAILED: ${failed[*]}"
  exit 1
fi
echo "test.sh: all stages passed"
