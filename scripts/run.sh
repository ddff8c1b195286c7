#!/usr/bin/env bash
# The main job in one command: builds what a run needs (evsil, evsil-plant, evsil-ecu; release,
# incremental, so later calls take seconds), then runs a scenario end to end: both processes on
# the bus in lockstep, the bus recorded, summary.json, report.md and the plots in runs/<name>-<time>/
# (or --out DIR). Needs only Rust (cargo); no set-up script, no font package, no environment variable.
#
#   scripts/run.sh                       # NEDC
#   scripts/run.sh cltc                  # any scenario of `evsil scenarios` (or a .toml path)
#   scripts/run.sh wltc --realtime --out /tmp/w    # and any `evsil run` option
#
# Runs in the current directory (relative --out paths are yours); exit status is evsil run's
# (0 criteria met, 1 criteria failed or a process died, 2 usage or set-up error).
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
if ! command -v cargo >/dev/null 2>&1; then
  echo "run.sh: cargo not found: install Rust (rustup, or your distribution's cargo), then run this again" >&2
  exit 2
fi
echo "run.sh: building evsil, evsil-plant, evsil-ecu (release)" >&2
cargo build --release -q --manifest-path "$root/Cargo.toml" -p evsil -p evsil-plant-process -p evsil-ecu-process
target="${CARGO_TARGET_DIR:-$root/target}"
case "$target" in /*) ;; *) target="$root/$target" ;; esac

# A scenario first unless the arguments start with an option (then the default, nedc).
if [ $# -eq 0 ] || [ "${1#-}" != "$1" ]; then
  set -- nedc "$@"
fi
exec "$target/release/evsil" run "$@"
