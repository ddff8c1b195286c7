#!/usr/bin/env python3
"""delay: The gateway delays chosen frames by a duration (order kept).
    scripts/faults/delay.py --from plant --delay 0.04 --duration 0.5

Inside scripts/netns-run for UDP buses. Prints one JSON summary line. See docs/faults.md.
"""

import _harness  # noqa: F401

from evsil_harness.faults import cli

raise SystemExit(cli("delay"))
