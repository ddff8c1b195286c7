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
