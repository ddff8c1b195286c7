#!/usr/bin/env python3
"""corrupt: The gateway flips bits in chosen frames (CRC left as it was, so the receiver must reject them).
    scripts/faults/corrupt.py --from vcu --id VCU_MotorCmd --every 2 --duration 1 --bit 30

Inside scripts/netns-run for UDP buses. Prints one JSON summary line. See docs/faults.md.
"""

import _harness  # noqa: F401

from evsil_harness.faults import cli

raise SystemExit(cli("corrupt"))
