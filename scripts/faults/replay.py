#!/usr/bin/env python3
"""replay: Frames recorded earlier, sent again with their original spacing.
    scripts/faults/replay.py --bus udp:239.74.163.3:43114 early.log --id VCU_MotorCmd

Inside scripts/netns-run for UDP buses. Prints one JSON summary line. See docs/faults.md.
"""

import _harness  # noqa: F401

from evsil_harness.faults import cli

raise SystemExit(cli("replay"))
