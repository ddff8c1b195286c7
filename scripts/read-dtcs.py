#!/usr/bin/env python3
"""Reads the VCU's DTCs with udsoncan over can-isotp, like a workshop tester.

    scripts/netns-run .venv/bin/python scripts/read-dtcs.py                  # the bench's UDP bus
    .venv/bin/python scripts/read-dtcs.py --bus socketcan:vcan0              # SocketCAN (the VM)
    scripts/netns-run .venv/bin/python scripts/read-dtcs.py --mask 0x08 --details --clear

Lists every DTC whose status matches the mask (default 0xFF: any bit set) with its status
bits; with --details also the snapshot (values at first detection) and the occurrence
counter; with --clear clears the memory afterwards. Exit status 0, 1 when a confirmed DTC
is present (for scripts), 2 when the VCU does not answer. The UDP bus is multicast: run it
inside scripts/netns-run (python-can's udp_multicast joins on every interface).
See docs/diagnostics.md for the DTCs, DIDs and services.
"""

from __future__ import annotations

import argparse
import struct
import sys

import can
import isotp
import udsoncan
from udsoncan.client import Client
from udsoncan.connections import PythonIsoTpConnection
from udsoncan.exceptions import NegativeResponseException, TimeoutException

NAMES = {
    0xC11087: "lost communication with the MCU (MCU_State missing)",
    0xC11187: "lost communication with the BMS (BMS_State missing)",
    0xC12187: "lost communication with the ESC (ESC_State missing)",
    0xC11082: "MCU_State E2E sequence error",
    0xC11182: "BMS_State E2E sequence error",
    0xC12182: "ESC_State E2E sequence error",
    0xC11083: "MCU_State E2E CRC/length error",
    0xC11183: "BMS_State E2E CRC/length error",
    0xC12183: "ESC_State E2E CRC/length error",
    0xC11081: "MCU_State SecOC failure",
    0xC11181: "BMS_State SecOC failure",
    0xC12181: "ESC_State SecOC failure",
    0x0A7D00: "BMS reports SOC low",
    0x1A0000: "BMS allows no discharge power",
    0x1A0100: "BMS reports FAULT",
    0x1A0200: "MCU in safe torque off while torque is requested",
    0x1A1000: "a VCU command out of its DBC range",
}
STATE = {0: "INIT", 1: "READY", 2: "DRIVE", 3: "DEGRADED", 4: "SAFE"}


class Scaled(udsoncan.DidCodec):
    def __init__(self, fmt: str, resolution: float):
        self.fmt, self.resolution = fmt, resolution

    def encode(self, value):
        return struct.pack(self.fmt, round(value / self.resolution))

    def decode(self, payload):
        return struct.unpack(self.fmt, payload)[0] * self.resolution

    def __len__(self):
        return struct.calcsize(self.fmt)


def j2012(dtc: int) -> str:
    """0xC11087 -> U0110-87."""
    a, b, ftb = (dtc >> 16) & 0xFF, (dtc >> 8) & 0xFF, dtc & 0xFF
    return f"{'PCBU'[a >> 6]}{(a >> 4) & 3:X}{a & 0xF:X}{b:02X}-{ftb:02X}"


def open_bus(url: str) -> can.BusABC:
    kind, _, rest = url.partition(":")
    if kind == "socketcan":
        return can.Bus(interface="socketcan", channel=rest or "vcan0")
    if kind == "udp":
        group, _, port = rest.partition(":")
        return can.Bus(interface="udp_multicast", channel=group or "239.74.163.2", port=int(port or 43113))
    raise SystemExit(f"--bus {url!r}: udp[:GROUP[:PORT]] or socketcan:IFACE")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bus", default="udp", help="udp[:GROUP[:PORT]] or socketcan:IFACE (default: udp)")
    ap.add_argument("--mask", type=lambda s: int(s, 0), default=0xFF, help="status mask (default 0xFF)")
    ap.add_argument("--details", action="store_true", help="snapshot and occurrence counter of each DTC")
    ap.add_argument("--clear", action="store_true", help="clear the DTC memory afterwards")
    ap.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for each response")
    args = ap.parse_args()

    cfg = dict(udsoncan.configs.default_client_config)
    cfg["request_timeout"] = args.timeout
    cfg["dtc_snapshot_did_size"] = 2
    cfg["extended_data_size"] = 1
    cfg["data_identifiers"] = {0x0100: Scaled(">h", 0.01), 0x0101: Scaled(">H", 0.01), 0x0102: Scaled(">B", 1),
                               0x0105: Scaled(">h", 0.1)}
    bus = open_bus(args.bus)
    addr = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=0x7E0, rxid=0x7E8)
    stack = isotp.CanStack(bus, address=addr, params={"tx_padding": 0xCC, "blocking_send": False})
    confirmed = False
    try:
        with Client(PythonIsoTpConnection(stack), config=cfg) as client:
            dtcs = client.get_dtc_by_status_mask(args.mask).service_data.dtcs
            print(f"{len(dtcs)} DTC(s) with status & {args.mask:#04x}")
            for d in dtcs:
                st = d.status
                bits = [n for n, on in (("testFailed", st.test_failed), ("thisCycle", st.test_failed_this_operation_cycle),
                                        ("pending", st.pending), ("confirmed", st.confirmed),
                                        ("sinceClear", st.test_failed_since_last_clear),
                                        ("warning", st.warning_indicator_requested)) if on]
                confirmed |= st.confirmed
                print(f"  {j2012(d.id)}  status {st.get_byte_as_int():#04x} [{', '.join(bits)}]  "
                      f"{NAMES.get(d.id, 'unknown')}")
                if args.details:
                    snap = client.get_dtc_snapshot_by_dtc_number(d.id, record_number=1).service_data.dtcs[0]
                    v = {s.did: s.data for s in snap.snapshots}
                    if v:
                        print(f"      first detected at {v[0x0100]:.2f} km/h, SOC {v[0x0101]:.2f} %, "
                              f"VCU {STATE.get(int(v[0x0102]), '?')}, torque request {v[0x0105]:.1f} Nm")
                    ext = client.get_dtc_extended_data_by_dtc_number(d.id, record_number=1, data_size=1)
                    print(f"      occurrences {ext.service_data.dtcs[0].extended_data[0].raw_data[0]}")
            if args.clear:
                client.clear_dtc(0xFFFFFF)
                print("DTC memory cleared")
    except TimeoutException as e:
        print(f"read-dtcs: the VCU does not answer on {args.bus} ({e}); is a run going?", file=sys.stderr)
        return 2
    except NegativeResponseException as e:
        print(f"read-dtcs: the VCU refused: {e}", file=sys.stderr)
        return 2
    finally:
        bus.shutdown()
    return 1 if confirmed else 0


if __name__ == "__main__":
    sys.exit(main())
