#!/usr/bin/env python3
"""range: The gateway rewrites a forwarded command to a value outside the physical range, with the real
counter, a recomputed CRC and (VCU_MotorCmd, VCU_BrakeCmd) a recomputed SecOC MAC.
    scripts/faults/range.py --value 3000 --duration 0.5          # VCU_MotorCmd.MotorTorqueReq = 3000 Nm

Inside scripts/netns-run for UDP buses. Prints one JSON summary line. See docs/faults.md.
"""

import _harness  # noqa: F401

from evsil_harness.faults import cli

raise SystemExit(cli("range"))
