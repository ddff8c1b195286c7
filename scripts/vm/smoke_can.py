"""python-can checks of the VM smoke test (scripts/vm/smoke.sh), run in the guest.

Prints one PASS/FAIL line per check. Exits 0 when every check could run (the
verdicts are in the lines), non-zero only if this script itself broke.
Usage: python smoke_can.py CHANNEL
"""

import socket
import struct
import sys
import time
from typing import Callable, List, Optional, Tuple

import can

# Frames a receiver may still see from earlier checks are drained first.
DRAIN_S = 0.2
RECV_TIMEOUT_S = 2.0


def bus(channel: str, **kwargs) -> can.BusABC:
    return can.Bus(interface="socketcan", channel=channel, **kwargs)


def drain(rx: can.BusABC) -> None:
    while rx.recv(DRAIN_S) is not None:
        pass


def check_round_trip(channel: str) -> Optional[str]:
    """A standard and an extended frame sent on one socket arrive on another, byte-exact."""
    with bus(channel) as tx, bus(channel) as rx:
        drain(rx)
        sent = [
            can.Message(arbitration_id=0x456, data=bytes([0x01, 0x02, 0x03]), is_extended_id=False),
            can.Message(arbitration_id=0x18FF50E5, data=bytes(range(8)), is_extended_id=True),
        ]
        for msg in sent:
            tx.send(msg)
        for want in sent:
            got = rx.recv(RECV_TIMEOUT_S)
            if got is None:
                return f"no frame 0x{want.arbitration_id:X} within {RECV_TIMEOUT_S} s"
            if (got.arbitration_id, got.is_extended_id, bytes(got.data)) != (
                want.arbitration_id,
                want.is_extended_id,
                bytes(want.data),
            ):
                return f"sent {want}, received {got}"
    return None


def check_timestamps(channel: str) -> Optional[str]:
    """Receive timestamps come from the kernel: inside [send, recv-return], increasing."""
    with bus(channel) as tx, bus(channel) as rx:
        drain(rx)
        stamps = []
        for i in range(3):
            before = time.time()
            tx.send(can.Message(arbitration_id=0x200 + i, data=b"\x00", is_extended_id=False))
            got = rx.recv(RECV_TIMEOUT_S)
            after = time.time()
            if got is None:
                return f"no frame within {RECV_TIMEOUT_S} s"
            # python-can takes the time from SO_TIMESTAMPNS (CLOCK_REALTIME, like
            # time.time()): a kernel stamp lies between the send and the return
            # of recv; 1 ms of slack for the two clocks' reading granularity.
            if not before - 0.001 <= got.timestamp <= after:
                return f"timestamp {got.timestamp:.6f} outside [{before:.6f}, {after:.6f}]"
            stamps.append(got.timestamp)
        if stamps != sorted(stamps) or len(set(stamps)) != len(stamps):
            return f"timestamps not strictly increasing: {stamps}"
    return check_raw_timestamp(channel)


def check_raw_timestamp(channel: str) -> Optional[str]:
    """A raw AF_CAN socket with SO_TIMESTAMPNS gets an SCM_TIMESTAMPNS control message."""
    so_timestampns = getattr(socket, "SO_TIMESTAMPNS", 35)
    can_frame = struct.Struct("=IB3x8s")
    with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as rx, socket.socket(
        socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW
    ) as tx:
        rx.setsockopt(socket.SOL_SOCKET, so_timestampns, 1)
        rx.settimeout(RECV_TIMEOUT_S)
        rx.bind((channel,))
        tx.bind((channel,))
        tx.send(can_frame.pack(0x7AB, 2, b"\xbe\xef" + bytes(6)))
        while True:
            frame, ancillary, _flags, _addr = rx.recvmsg(can_frame.size, socket.CMSG_SPACE(16))
            can_id, _dlc, _data = can_frame.unpack(frame)
            if can_id == 0x7AB:
                break
        stamps = [a for a in ancillary if a[0] == socket.SOL_SOCKET and a[1] == so_timestampns]
        if not stamps:
            return f"no SCM_TIMESTAMPNS in the ancillary data: {ancillary}"
        seconds, nanoseconds = struct.unpack("@ll", stamps[0][2][:16])
        if seconds <= 0 or not 0 <= nanoseconds < 1_000_000_000:
            return f"implausible kernel timestamp {seconds}.{nanoseconds:09d}"
    return None


def check_filters(channel: str) -> Optional[str]:
    """With can_filters the kernel delivers only the filtered IDs, in order."""
    filters = [
        {"can_id": 0x123, "can_mask": 0x7FF, "extended": False},
        {"can_id": 0x18DA00F1, "can_mask": 0x1FFF00FF, "extended": True},
    ]
    with bus(channel) as tx, bus(channel, can_filters=filters) as rx:
        if not getattr(rx, "_is_filtered", False):
            return "python-can fell back to software filtering (kernel refused CAN_RAW_FILTER)"
        drain(rx)
        traffic = [
            (0x100, False),
            (0x123, False),
            (0x124, False),
            (0x7FF, False),
            (0x123, True),  # same number, extended: must not pass the standard filter
            (0x18DA10F1, True),
            (0x18DA10F2, True),
            (0x123, False),
        ]
        for arbitration_id, extended in traffic:
            tx.send(can.Message(arbitration_id=arbitration_id, data=b"\x5a", is_extended_id=extended))
        want = [(0x123, False), (0x18DA10F1, True), (0x123, False)]
        got = []
        while True:
            msg = rx.recv(0.5)
            if msg is None:
                break
            got.append((msg.arbitration_id, msg.is_extended_id))
        if got != want:
            return f"delivered {[(hex(i), e) for i, e in got]}, wanted {[(hex(i), e) for i, e in want]}"
    return None


def main() -> int:
    channel = sys.argv[1] if len(sys.argv) > 1 else "vcan0"
    checks: List[Tuple[str, Callable[[str], Optional[str]]]] = [
        (f"python-can socketcan round trip on {channel} (standard + extended)", check_round_trip),
        ("kernel receive timestamps (python-can and raw SO_TIMESTAMPNS)", check_timestamps),
        ("python-can can_filters deliver only the filtered IDs (kernel filter)", check_filters),
    ]
    for name, check in checks:
        try:
            problem = check(channel)
        except Exception as error:  # a broken check is a failed check, not a crash
            problem = f"{type(error).__name__}: {error}"
        print(f"FAIL {name}: {problem}" if problem else f"PASS {name}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
