"""flood.py, spoof.py and replay.py stopped by SIGINT (Ctrl-C) or SIGTERM mid-fault: one JSON line with what
they sent so far, marked ``interrupted``, exit status 128 + the signal, no traceback (Ctrl-C printed a
KeyboardInterrupt traceback and SIGTERM ended them without a word, though the module promises the line)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading

import can
import pytest

from conftest import ROOT, in_private_netns
from evsil_harness import e2e
from evsil_harness.udpbus import open_bus

FAULTS = ROOT / "scripts" / "faults"
MOTOR_CMD = 0x0A0

pytestmark = pytest.mark.skipif(not in_private_netns(), reason="the scripts join UDP groups: run in scripts/netns-run")

_ports = iter(range(36_000 + os.getpid() % 4_000 * 2, 65_000, 2))


class RealCommands(threading.Thread):
    """VCU_MotorCmd at 15 Nm every 10 ms on ``bus``, for spoof.py to follow."""

    def __init__(self, db, bus):
        super().__init__(daemon=True)
        self.tx, self.bus, self.stop = e2e.E2eSender(db, "VCU_MotorCmd"), bus, threading.Event()

    def run(self):
        while not self.stop.wait(0.01):
            self.bus.send(self.tx.frame(MotorMode="DRIVE", MotorTorqueReq=15.0))


def first_frame(bus, wanted, timeout=20.0):
    """Waits for a frame of the script on the bus (so that it is mid-fault); None after ``timeout``."""
    import time

    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = bus.recv(timeout=0.1)
        if m is not None and wanted(m):
            return m
    return None


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.parametrize("name", ["flood", "spoof", "replay"])
def test_a_stop_signal_mid_fault_prints_what_was_sent(tmp_path, dbc, name, sig):
    url = f"udp:239.74.163.65:{next(_ports)}"
    bus = open_bus(url)
    real = None
    if name == "flood":
        args = ["--duration", "600", "--rate", "100"]
        wanted = lambda m: True  # noqa: E731
    elif name == "spoof":
        real = RealCommands(dbc, bus)
        real.start()
        args = ["--duration", "600"]
        wanted = lambda m: m.arbitration_id == MOTOR_CMD and \
            dbc.decode_message(MOTOR_CMD, m.data)["MotorTorqueReq"] == 250.0  # noqa: E731
    else:
        log = tmp_path / "two.log"  # a frame now and one 600 s later: interrupted in between
        log.write_text("(1.000000) vcan0 123#0011223344556677\n(601.000000) vcan0 123#0011223344556677\n")
        args = [str(log)]
        wanted = lambda m: m.arbitration_id == 0x123  # noqa: E731
    p = subprocess.Popen([sys.executable, str(FAULTS / f"{name}.py"), "--bus", url, *args], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True)
    try:
        assert first_frame(bus, wanted) is not None, f"{name}.py sent nothing"
        p.send_signal(sig)
        out, err = p.communicate(timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(timeout=10)
        if real is not None:
            real.stop.set()
            real.join(5)
        bus.shutdown()
    assert p.returncode == 128 + sig, (p.returncode, err)
    assert "Traceback" not in err, err
    d = json.loads(out.splitlines()[-1])
    assert d["fault"] == name and d["interrupted"] == signal.Signals(sig).name, d
    assert d["sent"] >= 1, d
    if name == "replay":
        assert (d["sent"], d["of"]) == (1, 2), d
    if name == "spoof":
        assert len(d["frames"]) == d["sent"], d
    assert f"interrupted by {signal.Signals(sig).name}" in err, err


def test_a_signal_before_the_bus_is_joined_still_prints_the_line(monkeypatch, capsys):
    """The handlers are in place before the bus is opened: a stop there is a line of 0 frames, not a traceback."""
    from evsil_harness import faults

    def opening(url):
        handler = signal.getsignal(signal.SIGTERM)
        assert callable(handler), "no handler for SIGTERM while the bus is joined: the default one kills the script"
        handler(signal.SIGTERM, None)  # as if SIGTERM came while the bus was being joined (no signal is sent)
        return can.Bus(interface="virtual", channel="evsil-t")

    monkeypatch.setattr(faults, "open_bus", opening)
    assert faults.main_flood(["--duration", "5"]) == 128 + signal.SIGTERM
    d = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert d == {"fault": "flood", "sent": 0, "interrupted": "SIGTERM"}, d
