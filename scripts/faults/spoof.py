#!/usr/bin/env python3
"""spoof: A forged VCU_MotorCmd asking for high torque, right after each real one, on the plant's bus.
    scripts/faults/spoof.py --bus udp:239.74.163.3:43114 --e2e valid --duration 0.5
    scripts/faults/spoof.py --bus udp:239.74.163.3:43114 --e2e invalid --set MotorTorqueReq=250

Inside scripts/netns-run for UDP buses. Prints one JSON summary line. See docs/faults.md.
"""

import _harness  # noqa: F401

from evsil_harness.faults import cli

raise SystemExit(cli("spoof"))
