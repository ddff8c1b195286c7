#!/usr/bin/env python3
"""freeze: SIGSTOP a process for a duration, then SIGCONT.
    scripts/faults/freeze.py $(pgrep -nx evsil-plant) --duration 0.3

Inside scripts/netns-run for UDP buses. Prints one JSON summary line. See docs/faults.md.
"""

import _harness  # noqa: F401

from evsil_harness.faults import cli

raise SystemExit(cli("freeze"))
