#!/usr/bin/env bash
# One-time set-up of a machine for evsil: system packages and the Python
# environment the tests and fault scripts use (.venv in the repository).
# Safe to run again; it only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."

APT_PACKAGES=(iproute2 can-utils python3-venv)

missing=()
for p in "${APT_PACKAGES[@]}"; do
  dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing ${missing[*]}"
  SUDO=""
  [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get -o DPkg::Lock::Timeout=300 update -qq || true
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get -o DPkg::Lock::Timeout=300 install -y -qq --no-install-recommends "${missing[@]}" \
    || echo "setup: warning: could not install ${missing[*]}; tests that need them will say so"
fi

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv"
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --disable-pip-version-check -r scripts/requirements.txt
# The SocketCAN test VM of scripts/test.sh (qemu, a kernel with vcan, virtme-ng): installed now,
# so that the test phase does not spend a minute on it.
echo "setup: the SocketCAN test VM (scripts/vm-test.sh --install-only)"
bash scripts/vm-test.sh --install-only
echo "setup: done (python: .venv/bin/python; build: cargo build --release)"
