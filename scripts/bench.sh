#!/usr/bin/env bash
# evsil's macro benchmarks: builds what they need, then runs bench/macro.py, which writes
# bench/results.json and bench/results.md (raw data, run directories and logs in bench/out/).
#
#   scripts/bench.sh                 all five: in-process CLTC-P vs FASTSim, lockstep over UDP,
#                                    real-time jitter (4 x 60 s), loop latency, memory over range-cltc
#                                    (about 15 minutes on two cores)
#   scripts/bench.sh --quick         fewer repetitions, 10 s real-time runs, one hour of range (about 3 min)
#   scripts/bench.sh --only engine,lockstep   a subset (engine, lockstep, realtime, latency, memory, sweep,
#                                    instructions: the engine's instruction count against its budget)
#
# Not part of the test suite or CI: the figures depend on the machine and its load, which the
# results record. Needs: cargo, python3 >= 3.10; for the FASTSim comparison bench/fastsim/setup.sh
# (called here; it installs FASTSim into bench/fastsim/.venv once); optional: perf or valgrind
# (profile; valgrind also for section 7, the instruction count, skipped without it), strace (system
# calls). CLTC-P is the table built into evsil (ecu/cycles/cltc_p.csv).
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"

python="${PYTHON:-python3}"
if ! "$python" -c 'import sys; sys.exit(sys.version_info < (3, 10))' 2>/dev/null; then
    echo "bench.sh: $python is missing or older than 3.10; set PYTHON=/path/to/python3" >&2
    exit 2
fi

echo "[bench] building (release): evsil, evsil-plant, evsil-ecu, the engine benchmark" >&2
cargo build --release -q -p evsil -p evsil-plant-process -p evsil-ecu-process
cargo bench -q -p evsil-tests --bench engine --no-run 2>/dev/null

exec "$python" "$root/bench/macro.py" "$@"
