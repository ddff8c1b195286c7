#!/usr/bin/env bash
# Build Rust test binaries on the host, then run them inside the VM (real
# vcan0/vcan1). Cargo itself never runs in the guest: compiling under
# emulation is slow, and the guest's cargo would share target/ with the host's
# without a working lock.
#
#   scripts/vm/cargo-test.sh [CARGO TEST ARGS...] [-- TEST BINARY ARGS...]
#   scripts/vm/cargo-test.sh --release -p evsil-bus --test transports -- socketcan
#
# VM options come from the environment (EVSIL_VM_TIMEOUT, EVSIL_VM_VIRTIOFS, ...;
# see scripts/vm-test.sh --help). Exits non-zero if the build or any binary fails.
set -euo pipefail
repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd -P)
cd "$repo"

cargo_args=()
while [ $# -gt 0 ] && [ "$1" != "--" ]; do cargo_args+=("$1"); shift; done
[ $# -eq 0 ] || shift

list=$(mktemp "${TMPDIR:-/tmp}/evsil-vm-tests.XXXXXX")
trap 'rm -f "$list"' EXIT

echo "cargo-test: cargo test --no-run ${cargo_args[*]}" >&2
# One "package-dir<TAB>package-name<TAB>executable" line per test binary.
cargo test --no-run --message-format=json-render-diagnostics "${cargo_args[@]}" | python3 -c '
import json, os, sys
for line in sys.stdin:
    try:
        msg = json.loads(line)
    except ValueError:
        continue
    if msg.get("reason") == "compiler-artifact" and msg.get("executable") and msg.get("profile", {}).get("test"):
        print("\t".join([os.path.dirname(msg["manifest_path"]), msg["target"]["name"], msg["executable"]]))
' >"$list"
if [ ! -s "$list" ]; then
  echo "cargo-test: cargo built no test binary for: ${cargo_args[*]}" >&2
  exit 1
fi
echo "cargo-test: $(wc -l <"$list") test binaries; running them in the VM" >&2
status=0
"$repo/scripts/vm-test.sh" -- bash "$repo/scripts/vm/run-tests.sh" "$list" "$@" || status=$?
exit "$status"
