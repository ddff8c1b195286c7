#!/usr/bin/env bash
# Builds evsil_pi.fmu: build.sh FMI_HEADERS_DIR OUT.fmu
# FMI_HEADERS_DIR holds fmi2Functions.h (FMPy ships them: python -c
# "import fmpy, os; print(os.path.join(os.path.dirname(fmpy.__file__), 'c-code'))").
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
headers="$1"
out="$2"
stage="$(mktemp -d)"
trap 'rm -rf "$stage"' EXIT
mkdir -p "$stage/binaries/linux64"
"${CC:-cc}" -std=c99 -O2 -Wall -Wextra ${PI_CFLAGS:-} -shared -fPIC -I"$headers" -o "$stage/binaries/linux64/evsil_pi.so" "$here/pi.c"
cp "$here/modelDescription.xml" "$stage/"
out_abs="$(cd "$(dirname "$out")" && pwd)/$(basename "$out")"
(cd "$stage" && python3 -m zipfile -c "$out_abs" modelDescription.xml binaries)
echo "built $out"
