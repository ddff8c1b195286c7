#!/usr/bin/env python3
"""drop: The gateway drops chosen frames (or everything from one side) for a duration.
    scripts/faults/drop.py --from plant --id MCU_State --duration 0.3
    scripts/faults/drop.py --from vcu --duration 0.3            # every VCU frame

Inside scripts/netns-run for UDP buses. Prints one JSON summary line. See docs/faults.md.
"""

import _harness  # noqa: F401

from evsil_harness.faults import cli

raise SystemExit(cli("drop"))
