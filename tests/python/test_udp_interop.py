"""evsil and python-can on one UDP multicast bus, both ways, byte for byte."""

from __future__ import annotations

import re
import signal
import socket
import struct
import time

import can
import msgpack
import pytest
from can.interfaces.udp_multicast.utils import pack_message

from conftest import UDP_GROUP, UDP_PORT, candump_frame

LINE = re.compile(r"^\((\d{10})\.(\d{6})\) (\S+) (\S+)$")


def messages() -> list[can.Message]:
    """One of each kind python-can users send."""
    return [
        can.Message(arbitration_id=0x120, is_extended_id=False, data=bytes(range(8))),
        can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b""),
        can.Message(arbitration_id=0x000, is_extended_id=False, data=b"\xff"),
        can.Message(arbitration_id=0x1ABCDEF0, is_extended_id=True, data=b"\x11\x22"),
        can.Message(arbitration_id=0x00000005, is_extended_id=True, data=b"\x00" * 8),
        can.Message(arbitration_id=0x123, is_extended_id=False, is_remote_frame=True, dlc=4),
        can.Message(arbitration_id=0x123, is_extended_id=False, is_remote_frame=True, dlc=0),
        can.Message(arbitration_id=0x18DAF110, is_extended_id=True, is_remote_frame=True, dlc=8),
        can.Message(arbitration_id=0x040, is_extended_id=False, is_error_frame=True, data=bytes([0, 4, 0, 0, 0, 0, 0, 0])),
    ]


def test_python_can_to_evsil_dump(evsil, pycan_bus):
    sent = messages()
    dump = evsil.start_dump("--bus", "udp", "--count", str(len(sent)), "--duration", "10")
    t0 = time.time()
    for m in sent:
        pycan_bus.send(m)
    out, err, code = evsil.finish(dump)
    assert code == 0, err
    lines = out.splitlines()
    assert [LINE.match(l).group(4) for l in lines] == [candump_frame(m) for m in sent], out
    for l in lines:
        secs, micros = int(LINE.match(l).group(1)), int(LINE.match(l).group(2))
        assert abs(secs + micros * 1e-6 - t0) < 5, f"receive time {l} is not now"
    assert f"{len(sent)} frames received" in err
    assert "malformed 0" in err and "own echoes skipped 0" in err, err


def test_evsil_send_to_python_can(evsil, pycan_bus):
    frames = ["120#0011223344556677", "7FF#", "1ABCDEF0#1122", "123#R", "123#R5", "20000040#0004000000000000"]
    r = evsil.run("send", "--bus", "udp", *frames)
    assert r.returncode == 0, r.stderr
    got = []
    while len(got) < len(frames):
        m = pycan_bus.recv(timeout=5)
        assert m is not None, f"python-can received only {got}"
        got.append(m)
    assert [candump_frame(m) for m in got] == frames
    assert [(m.is_extended_id, m.is_remote_frame, m.is_error_frame, m.dlc) for m in got] == [
        (False, False, False, 8),
        (False, False, False, 0),
        (True, False, False, 2),
        (False, True, False, 0),
        (False, True, False, 5),
        (False, False, True, 8),
    ]
    assert pycan_bus.recv(timeout=0.2) is None, "evsil sent more than asked"


def group_socket() -> socket.socket:
    """A plain socket on evsil's default group (joined on loopback), to see the raw datagrams."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    sock.bind(("", UDP_PORT))
    sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, socket.inet_aton(UDP_GROUP) + socket.inet_aton("127.0.0.1"))
    sock.settimeout(5)
    return sock


def test_datagrams_equal_python_cans_own_bytes(evsil, netns):
    """What evsil puts on the wire is what pack_message makes, timestamp apart."""
    sock = group_socket()
    try:
        sent = messages()
        r = evsil.run("send", "--bus", "udp", *[candump_frame(m) for m in sent])
        assert r.returncode == 0, r.stderr
        for m in sent:
            raw, (src, port) = sock.recvfrom(4096)
            assert src == "127.0.0.1" and port != UDP_PORT, "evsil sends from its own ephemeral port"
            ts = msgpack.unpackb(raw)["timestamp"]
            assert isinstance(ts, float) and abs(ts - time.time()) < 5
            m.timestamp = ts
            assert raw == pack_message(m), f"{candump_frame(m)}:\n evsil  {raw.hex()}\n python {pack_message(m).hex()}"
    finally:
        sock.close()


def test_batched_datagrams_are_python_cans_messages_one_after_the_other(evsil, pycan_bus):
    """`udp+batch`: one send in one datagram, made of exactly pack_message's bytes; python-can peers
    can still send into such a bus (a datagram of one message is a batch of one)."""
    sock = group_socket()
    try:
        sent = messages()
        r = evsil.run("send", "--bus", "udp+batch", *[candump_frame(m) for m in sent])
        assert r.returncode == 0, r.stderr
        raw = sock.recv(4096)
        unpacker = msgpack.Unpacker(raw=False)
        unpacker.feed(raw)
        maps = list(unpacker)
        assert len(maps) == len(sent), f"one datagram holds the whole send: {len(maps)} of {len(sent)} messages"
        # Each message stamped with the send's time, 1 us after the one before (as float64 seconds,
        # whose step is about 0.24 us now: 0.7 to 1.2 us): the order sent, which a recorder restores
        # when the kernel delivers frames out of order.
        stamps = [fields["timestamp"] for fields in maps]
        assert all(0.5e-6 < b - a < 1e-3 for a, b in zip(stamps, stamps[1:])), [b - a for a, b in zip(stamps, stamps[1:])]
        assert abs(stamps[0] - time.time()) < 60, stamps
        offset = 0
        for m, fields in zip(sent, maps):
            m.timestamp = fields["timestamp"]
            one = pack_message(m)
            assert raw[offset:offset + len(one)] == one, candump_frame(m)
            offset += len(one)
        assert offset == len(raw)
        sock.settimeout(0.2)
        with pytest.raises(socket.timeout):
            sock.recv(4096)
        # python-can cannot read the batch (it is one datagram with trailing bytes) ...
        with pytest.raises(Exception):
            msgpack.unpackb(raw)
    finally:
        sock.close()
    # ... but its own frames reach an evsil receiver of a batched bus.
    dump = evsil.start_dump("--bus", "udp+batch", "--count", str(len(sent)), "--duration", "10")
    for m in sent:
        pycan_bus.send(m)
    out, err, code = evsil.finish(dump)
    assert code == 0, err
    assert [LINE.match(l).group(4) for l in out.splitlines()] == [candump_frame(m) for m in sent], out
    assert "malformed 0" in err, err


def test_evsil_skips_malformed_and_fd_datagrams(evsil, pycan_bus):
    dump = evsil.start_dump("--bus", "udp", "--count", "1", "--duration", "10")
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
        for junk in [b"", b"\x80\x81", b"not msgpack", msgpack.packb({"arbitration_id": 1, "bogus": 2}),
                     msgpack.packb({"arbitration_id": 0x900, "is_extended_id": False})]:
            raw.sendto(junk, (UDP_GROUP, UDP_PORT))
        pycan_bus.send(can.Message(arbitration_id=0x100, is_fd=True, data=bytes(12)))
        pycan_bus.send(can.Message(arbitration_id=0x101, is_extended_id=False, data=b"\x01"))
    finally:
        raw.close()
    out, err, code = evsil.finish(dump)
    assert code == 0, err
    assert out.splitlines()[0].endswith(" vcan0 101#01"), out
    assert "malformed 5" in err and "unsupported (CAN FD) 1" in err, err


def test_dump_decodes_with_the_dbc(evsil, pycan_bus, dbc):
    msg = dbc.get_message_by_name("MCU_State")
    data = msg.encode({"MCU_State_CRC": 0, "MCU_State_Counter": 2, "McuState": "RUN", "MotorSpeed": 1200,
                       "MotorTorque": -12.5, "MotorTorqueMaxDrive": 300, "MotorTorqueMaxRegen": 150,
                       "MotorPowerElec": 20.5})
    dump = evsil.start_dump("--bus", "udp", "--count", "1", "--decode")
    pycan_bus.send(can.Message(arbitration_id=msg.frame_id, is_extended_id=False, data=data))
    out, err, code = evsil.finish(dump)
    assert code == 0, err
    for expected in ["MCU_State(", "McuState: RUN,", "MotorSpeed: 1200 rpm,", "MotorTorque: -12.5 Nm,",
                     "MotorPowerElec: 20.5 kW", "E2E: CRC WRONG"]:
        assert expected in out, out


def test_sigterm_stops_dump_and_flushes_the_log(evsil, pycan_bus, tmp_path):
    log = tmp_path / "run.log"
    dump = evsil.start_dump("--bus", "udp", "--log", str(log), "--quiet")
    sent = messages()
    for m in sent:
        pycan_bus.send(m)
    # Wait until evsil has them (the log is buffered: the file stays empty until the flush on exit).
    time.sleep(0.3)
    out, err, code = evsil.finish(dump, sig=signal.SIGTERM)
    assert code == 0, err
    assert "SIGTERM" in err and f"{len(sent)} frames received" in err, err
    assert [l.split()[2] for l in log.read_text().splitlines()] == [candump_frame(m) for m in sent]


def test_socketcan_without_kernel_support_fails_clearly(evsil):
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
        has_can = True
    except OSError:
        has_can = False
    if has_can and (socket.if_nameindex() and "vcan0" in [n for _, n in socket.if_nameindex()]):
        pytest.skip("this host has CAN and vcan0: nothing to refuse")
    r = evsil.run("dump", "--bus", "socketcan:vcan0", "--count", "1", timeout=10)
    assert r.returncode == 2
    if has_can:
        assert "vcan0 does not exist: create it with scripts/vcan-up.sh vcan0, or use --bus udp" in r.stderr
    else:
        assert "this kernel has no CAN support (AF_CAN refused): use --bus udp, or run inside scripts/vm-test.sh" in r.stderr


def test_recorder_loses_nothing_in_a_burst(evsil, pycan_bus, tmp_path):
    """4000 frames as fast as python-can sends them (2 s of a 2000 frames/s bench)."""
    n = 4000
    log = tmp_path / "burst.log"
    dump = evsil.start_dump("--bus", "udp", "--count", str(n), "--quiet", "--log", str(log), "--duration", "20")
    for i in range(n):
        pycan_bus.send(can.Message(arbitration_id=0x100 + i % 16, is_extended_id=False, data=i.to_bytes(4, "little")))
    _, err, code = evsil.finish(dump, timeout=25)
    assert code == 0, err
    assert f"{n} frames received (count reached)" in err, err
    got = [int.from_bytes(bytes.fromhex(l.split("#")[1]), "little") for l in log.read_text().splitlines()]
    assert got == list(range(n)), "frames lost or reordered"
