"""candump logs between evsil, python-can and can-utils, both ways."""

from __future__ import annotations

import shutil
import subprocess

import can
import pytest

from conftest import candump_frame
from test_udp_interop import messages


def test_python_can_reads_evsils_log(evsil, pycan_bus, tmp_path):
    log = tmp_path / "evsil.log"
    sent = messages()
    dump = evsil.start_dump("--bus", "udp", "--log", str(log), "--count", str(len(sent)), "--quiet")
    for m in sent:
        pycan_bus.send(m)
    _, err, code = evsil.finish(dump)
    assert code == 0, err
    text = log.read_text()
    # candump -l layout: 10-digit seconds, 6-digit micros, interface, frame.
    for line, m in zip(text.splitlines(), sent):
        ts, iface, frame = line.split(" ")
        assert len(ts) == 19 and ts[0] == "(" and ts[11] == "." and iface == "vcan0", line
        assert frame == candump_frame(m)
    read = list(can.LogReader(str(log)))
    assert len(read) == len(sent)
    for got, want in zip(read, sent):
        if want.is_error_frame:
            # python-can's reader only knows error frames of class CAN_ERR_BUSERROR (0x80).
            assert got.arbitration_id & 0x1FFFFFFF == want.arbitration_id and got.data == want.data
            continue
        assert (got.arbitration_id, got.is_extended_id, got.is_remote_frame, got.dlc, bytes(got.data)) == (
            want.arbitration_id, want.is_extended_id, want.is_remote_frame, want.dlc, bytes(want.data)
        ), f"{got} != {want}"
    if shutil.which("log2long"):
        # can-utils parses every line evsil wrote.
        long = subprocess.run(["log2long"], input=text, capture_output=True, text=True, timeout=10)
        assert long.returncode == 0 and len(long.stdout.splitlines()) == len(sent), long.stdout + long.stderr
        assert "ERRORFRAME" in long.stdout and "remote request" in long.stdout


def test_evsil_reads_python_cans_log(evsil, tmp_path):
    log = tmp_path / "pycan.log"
    sent = [m for m in messages() if not m.is_error_frame]
    for i, m in enumerate(sent):
        m.timestamp = 1_700_000_000.0 + i * 0.010
        m.channel = "vcan0"
    with can.Logger(str(log)) as logger:
        for m in sent:
            logger.on_message_received(m)
    with log.open("a") as f:
        f.write("this line is not a frame\n(1700000001.000000) vcan0 123##1112233\n")
    r = evsil.run("dump", "--from", str(log))
    assert r.returncode == 1, r.stderr  # a bad line: printed, counted, exit status 1
    lines = r.stdout.splitlines()
    assert len(lines) == len(sent), r.stdout
    for line, m in zip(lines, sent):
        secs = m.timestamp
        want_ts = f"({int(secs):010d}.{round((secs - int(secs)) * 1e6):06d})"
        want_frame = candump_frame(m)
        if m.is_remote_frame:
            want_frame = want_frame.split("#")[0] + "#R"  # python-can's Logger does not write the RTR DLC
        assert line == f"{want_ts} vcan0 {want_frame}"
    assert f"line {len(sent) + 1}: " in r.stderr and "is not a timestamp" in r.stderr, r.stderr
    assert f"line {len(sent) + 2}: CAN FD frame skipped" in r.stderr, r.stderr
    assert f"{len(sent)} frames read" in r.stderr and "2 lines skipped: 1 bad, 1 CAN FD" in r.stderr
    assert f"1 line is not a candump frame (first: line {len(sent) + 1})" in r.stderr, r.stderr


def test_evsil_reads_can_utils_lines(evsil, tmp_path):
    log = tmp_path / "can-utils.log"
    log.write_text(
        "(1436509052.249713) vcan0 044#2A366C2BBA\n"
        "(1436509052.249714) vcan0 12345678#deadbeef\n"
        "(1436509052.249715) vcan0 123#R3\n"
        "(1436509052.249716) vcan0 20000004#0004000000000000\n"
        "(1436509052.249717) vcan0 321#11.22.33\n"
    )
    r = evsil.run("dump", "--from", str(log))
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines() == [
        "(1436509052.249713) vcan0 044#2A366C2BBA",
        "(1436509052.249714) vcan0 12345678#DEADBEEF",
        "(1436509052.249715) vcan0 123#R3",
        "(1436509052.249716) vcan0 20000004#0004000000000000",
        "(1436509052.249717) vcan0 321#112233",
    ]


@pytest.mark.skipif(not shutil.which("asc2log"), reason="can-utils asc2log is not installed")
def test_evsil_reads_what_can_utils_writes(evsil, tmp_path):
    """asc2log (can-utils) writes log lines with its own sprint_canframe."""
    asc = tmp_path / "in.asc"
    asc.write_text(
        "date Sat Jan 1 00:00:00 2022\nbase hex  timestamps absolute\n"
        "   0.010000 1  120             Rx   d 3 01 02 03\n"
        "   0.020000 1  1ABCDEF0x       Rx   d 2 11 22\n"
        "   0.030000 1  123             Rx   r\n"
    )
    out = tmp_path / "out.log"
    r = subprocess.run(["asc2log", "-I", str(asc), "-O", str(out)], capture_output=True, text=True, timeout=10)
    assert r.returncode == 0, r.stderr
    written = [l.split()[2] for l in out.read_text().splitlines()]
    r = evsil.run("dump", "--from", str(out))
    assert r.returncode == 0 and "0 lines skipped" in r.stderr, r.stderr
    assert [l.split()[2] for l in r.stdout.splitlines()] == written
    assert written[:2] == ["120#010203", "1ABCDEF0#1122"]
