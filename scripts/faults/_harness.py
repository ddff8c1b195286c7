"""Makes the harness package (harness/evsil_harness) importable from scripts/faults/."""

import pathlib
import sys

_TESTS = pathlib.Path(__file__).resolve().parents[2] / "harness"
if str(_TESTS) not in sys.path:
    sys.path.insert(0, str(_TESTS))
