"""The tester's side of the VCU's diagnostic server: udsoncan over can-isotp.

One home for what a tester needs to know about the VCU (docs/diagnostics.md): the
addresses, the data identifiers and their scaling, the SecurityAccess key algorithm, the
DTC numbers and names. Used by the interop tests (UDP and, in the VM, SocketCAN) and by
``scripts/read-dtcs.py``.

    bus = can.Bus(interface="socketcan", channel="vcan0")
    with uds_client(bus) as client:
        client.read_data_by_identifier(VIN_DID)

The imports of udsoncan and can-isotp are inside the functions: the rest of the harness
does not need them.
"""

from __future__ import annotations

import struct

REQUEST_ID, RESPONSE_ID, FUNCTIONAL_ID = 0x7E0, 0x7E8, 0x7DF
PADDING = 0xCC

# Data identifiers (docs/diagnostics.md).
VIN_DID, SW_VERSION_DID, SERIAL_DID = 0xF190, 0xF195, 0xF18C
SPEED_DID, SOC_DID, STATE_DID, TARGET_DID, PEDALS_DID, TORQUE_DID = (
    0x0100, 0x0101, 0x0102, 0x0103, 0x0104, 0x0105)
KP_DID, KI_DID, SPEED_LIMIT_DID = 0x0300, 0x0301, 0x0302

# VcuState values (DBC value table of VCU_Status.VcuState).
STATE = {0: "INIT", 1: "READY", 2: "DRIVE", 3: "DEGRADED", 4: "SAFE"}

# The VCU's DTCs, 3-byte SAE J2012 numbers (docs/diagnostics.md).
DTC_NAMES = {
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
LOST_COMMUNICATION = {0xC11087: "U0110-87 MCU", 0xC11187: "U0111-87 BMS", 0xC12187: "U0121-87 ESC"}


def j2012(dtc: int) -> str:
    """The SAE J2012 text of a 3-byte DTC: 0xC11087 -> U0110-87."""
    a, b, ftb = (dtc >> 16) & 0xFF, (dtc >> 8) & 0xFF, dtc & 0xFF
    return f"{'PCBU'[a >> 6]}{(a >> 4) & 3:X}{a & 0xF:X}{b:02X}-{ftb:02X}"


def key_for(seed: int) -> int:
    """SecurityAccess level 1 (docs/diagnostics.md): key = rotl32(seed ^ 0x4556534C, 5) + 0x20171125."""
    x = (seed ^ 0x4556534C) & 0xFFFFFFFF
    return ((((x << 5) | (x >> 27)) & 0xFFFFFFFF) + 0x20171125) & 0xFFFFFFFF


def security_algo(level, seed, params=None) -> bytes:
    """udsoncan's ``security_algo`` hook: the key for a 4-byte seed."""
    return struct.pack(">I", key_for(struct.unpack(">I", bytes(seed))[0]))


def _scaled_codec():
    import udsoncan

    class Scaled(udsoncan.DidCodec):
        """A DID of big-endian integers times a resolution (one value, or a tuple)."""

        def __init__(self, fmt: str, resolution: float):
            self.fmt, self.resolution = fmt, resolution

        def encode(self, value):
            return struct.pack(self.fmt, round(value / self.resolution))

        def decode(self, payload):
            v = struct.unpack(self.fmt, payload)
            return v[0] * self.resolution if len(v) == 1 else tuple(x * self.resolution for x in v)

        def __len__(self):
            return struct.calcsize(self.fmt)

    return Scaled


def client_config(request_timeout: float = 3.0, p2_timeout: float = 1.0) -> dict:
    """A udsoncan client configuration for the VCU: its DIDs, its key algorithm, and a
    P2client that is P2server (50 ms) plus the bench's network, not the 50 ms alone
    (ISO 14229-2; a request waits up to a tick to be read)."""
    import udsoncan

    scaled = _scaled_codec()
    cfg = dict(udsoncan.configs.default_client_config)
    cfg["data_identifiers"] = {
        VIN_DID: udsoncan.AsciiCodec(17),
        SW_VERSION_DID: udsoncan.AsciiCodec(16),
        SERIAL_DID: udsoncan.AsciiCodec(10),
        SPEED_DID: scaled(">h", 0.01),
        SOC_DID: scaled(">H", 0.01),
        STATE_DID: scaled(">B", 1),
        TARGET_DID: scaled(">H", 0.01),
        PEDALS_DID: scaled(">HH", 0.01),
        TORQUE_DID: scaled(">h", 0.1),
        KP_DID: scaled(">H", 0.01),
        KI_DID: scaled(">H", 0.001),
        SPEED_LIMIT_DID: scaled(">H", 0.1),
        0x1234: scaled(">H", 1),  # not the VCU's: for the negative response
    }
    cfg["security_algo"] = security_algo
    cfg["request_timeout"] = request_timeout
    cfg["p2_timeout"] = p2_timeout
    cfg["use_server_timing"] = False
    cfg["dtc_snapshot_did_size"] = 2
    cfg["extended_data_size"] = 1
    return cfg


def uds_client(bus, *, isotp_params: dict | None = None, **config):
    """A udsoncan ``Client`` on ``bus`` (any python-can bus) at the VCU's physical
    addresses, padded like the VCU pads. ``isotp_params`` adds to can-isotp's parameters;
    ``config`` goes to :func:`client_config`. Use it as a context manager."""
    import isotp
    from udsoncan.client import Client
    from udsoncan.connections import PythonIsoTpConnection

    addr = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=REQUEST_ID, rxid=RESPONSE_ID)
    params = {"tx_padding": PADDING, "blocking_send": False, **(isotp_params or {})}
    stack = isotp.CanStack(bus, address=addr, params=params)
    return Client(PythonIsoTpConnection(stack), config=client_config(**config))
