#!/usr/bin/env bash
# Create bench/fastsim/.venv and install the pinned FASTSim stack into it.
#
# Idempotent and quiet: prints nothing when the venv is already up to date, so scripts/bench.sh can call
# it on every run. Reinstalls when requirements.txt changes (tracked by a hash stamp inside the venv) or
# when the venv's interpreter no longer starts (e.g. the base Python was upgraded underneath it).
#
# Env: PYTHON  interpreter to build the venv from (default: python3; FASTSim 3.1 needs 3.10..3.15).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="$here/.venv"
requirements="$here/requirements.txt"
stamp="$venv/.evsil-requirements.sha256"
base_python="${PYTHON:-python3}"

if ! "$venv/bin/python" -c 'import sys' >/dev/null 2>&1; then
    if ! command -v "$base_python" >/dev/null 2>&1; then
        echo "setup.sh: '$base_python' not found; install Python >= 3.10 or set PYTHON=/path/to/python3" >&2
        exit 1
    fi
    rm -rf "$venv"
    "$base_python" -m venv "$venv"
fi

want="$(sha256sum "$requirements" | cut -d' ' -f1)"
if [[ ! -f "$stamp" || "$(cat "$stamp")" != "$want" ]]; then
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$requirements"
    echo "$want" >"$stamp"
fi
