#!/usr/bin/env python3
"""flood: A burst of high-rate frames: unknown IDs, and known IDs with junk that fails E2E.
    scripts/faults/flood.py --bus udp:239.74.163.2:43113 --duration 2 --rate 4000

Inside scripts/netns-run for UDP buses. Prints one JSON summary line. See docs/faults.md.
"""

import _harness  # noqa: F401

from evsil_harness.faults import cli

raise SystemExit(cli("flood"))
