#!/usr/bin/env bash
# The test command: Rust unit and integration tests, then the Python interop
# tests inside a private network namespace (python-can's UDP bus must never
# put multicast on a real interface).
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TERM_COLOR=${CARGO_TERM_COLOR:-never}

echo "== cargo build --release"
cargo build --release --workspace
echo "== cargo test"
cargo test --release --workspace --no-fail-fast
if [ -d tests/python ] && ls tests/python/test_*.py >/dev/null 2>&1; then
  echo "== pytest (inside scripts/netns-run)"
  scripts/netns-run .venv/bin/python -m pytest -q tests/python
fi
# Real SocketCAN (vcan0/vcan1, can-gw) in one VM boot: smoke test, SocketCAN Rust tests, tests/vm.
# vm-test.sh kills the VM after --timeout s; timeout(1) bounds the whole step.
echo "== SocketCAN in a VM (scripts/vm/ci.sh)"
timeout --kill-after=30 600 scripts/vm/ci.sh --workspace --timeout 540
