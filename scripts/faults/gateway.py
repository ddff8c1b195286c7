#!/usr/bin/env python3
"""The fault-injection gateway: forwards between the VCU's bus and the plant's bus under fault rules.

    scripts/netns-run bash      # every UDP peer inside the private namespace
    evsil-ecu   --realtime --bus udp:239.74.163.2:43113 ... &
    evsil-plant --realtime --bus udp:239.74.163.3:43114 ... &
    scripts/faults/gateway.py --vcu-bus udp:239.74.163.2:43113 --plant-bus udp:239.74.163.3:43114 &
    scripts/faults/drop.py --from plant --id MCU_State --duration 0.3

See docs/faults.md.
"""

import _harness  # noqa: F401

from evsil_harness.gateway import main

raise SystemExit(main())
