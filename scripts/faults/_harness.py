"""Makes the harness package (tests/python/evsil_harness) importable from scripts/faults/."""

import pathlib
import sys

_TESTS = pathlib.Path(__file__).resolve().parents[2] / "tests" / "python"
if str(_TESTS) not in sys.path:
    sys.path.insert(0, str(_TESTS))
