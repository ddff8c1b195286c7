#!/usr/bin/env bash
# Runs inside the VM (see scripts/vm/cargo-test.sh): each test binary of LIST
# from its package folder, as `cargo test` would, with ARGS.
#   run-tests.sh LIST [ARGS...]
set -u
list=$1
shift
failed=()
count=0
while IFS=$'\t' read -r dir target exe; do
  count=$((count + 1))
  echo "     Running $target (${exe#"${EVSIL_VM_REPO:-}"/})"
  if ! (cd "$dir" && CARGO_MANIFEST_DIR=$dir "$exe" "$@"); then
    failed+=("$target")
  fi
done <"$list"
if [ ${#failed[@]} -gt 0 ]; then
  echo "run-tests: ${#failed[@]} of $count test binaries failed: ${failed[*]}"
  exit 1
fi
echo "run-tests: all $count test binaries passed"
