"""End-to-end `evsil run`: both node processes on the UDP bus (inside the
private namespace of scripts/netns-run), recorded, analysed.

- NEDC in lockstep meets its tracking target;
- two lockstep runs give identical logs (frame sequences, timestamps aside), and
  so does one with each tick's frames batched in one datagram;
- a short real-time run records every frame the nodes sent;
- killing one process makes `evsil run` fail with a clear message and a
  partial result.
"""

from __future__ import annotations

import json
import os
import pathlib
import signal
import subprocess
import time

import pytest

from conftest import ROOT

HANDSHAKE = "701#FFFFFFFF"  # SIL_TickAck with the HELLO index: start-up only


def run(evsil_bin, *args, timeout=120):
    return subprocess.run(
        [str(evsil_bin), "run", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def summary(out: pathlib.Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def frames(log: pathlib.Path) -> list[str]:
    """The log's frames as ID#DATA, without timestamps and start-up handshake."""
    seq = []
    for line in log.read_text().splitlines():
        parts = line.split()
        if len(parts) == 3 and not parts[2].startswith(HANDSHAKE):
            seq.append(parts[2])
    return seq


def test_nedc_lockstep_meets_its_tracking_target(evsil_bin, netns, tmp_path):
    out = tmp_path / "nedc"
    r = run(evsil_bin, "nedc", "--bus", "udp", "--out", str(out), "--quiet")
    assert r.returncode == 0, r.stderr
    s = summary(out)
    print(f"NEDC lockstep: RMS error {s['speed_rms_error_kmh']:.3f} km/h, {s['wall_time_s']:.1f} s wall")
    assert s["mode"] == "lockstep"
    assert s["speed_rms_error_kmh"] <= 1.0
    assert abs(s["distance_km"] - 11.013) < 0.05
    assert s["log_complete"] is True
    assert s["pass"] is True


def test_lockstep_logs_are_identical_run_to_run_and_with_batched_datagrams(evsil_bin, netns, tmp_path):
    """Two runs give the same log; so does a third whose bus puts each tick's frames in one datagram
    (`udp+batch`): the packing changes how fast a run goes, never what it records."""
    logs = []
    buses = ["udp", "udp", "udp+batch"]
    for i, bus in enumerate(buses):
        out = tmp_path / f"run{i}"
        r = run(evsil_bin, "accel-250", "--set", "duration=30", "--bus", bus, "--out", str(out), "--quiet")
        assert r.returncode in (0, 1), r.stderr  # accel-250's v_max criterion needs the full 100 s
        logs.append(frames(out / "bus.log"))
        s = summary(out)
        assert s["log_complete"] is True
        assert s["bus"].startswith(bus + ":"), f"ran on {s['bus']}, not {bus}"
        assert s["bus_malformed"] == {"plant": 0, "vcu": 0}, "every datagram of the run was read whole"
        rec = s["recorder"]
        assert rec["malformed"] == rec["lost_markers"] == rec["foreign"] == 0, rec
        assert rec["frames_logged"] == s["frames_total"] + s["frames_protocol"]["hello"] + s["frames_protocol"]["recorder_acks"], (rec, s)
        print(f"{bus}: recorder {rec}")
    a = logs[0]
    assert len(a) > 20_000
    for bus, b in zip(buses[1:], logs[1:]):
        first = next((i for i, (x, y) in enumerate(zip(a, b)) if x != y), min(len(a), len(b)))
        assert a == b, f"{bus}: logs differ at frame {first} of {len(a)}/{len(b)}: {a[first:first+3]} vs {b[first:first+3]}"
    # And the traces are byte for byte the same.
    traces = [(tmp_path / f"run{i}" / "trace.csv").read_bytes() for i in range(len(buses))]
    assert traces[0] == traces[1] == traces[2]


def test_short_realtime_run_records_every_frame(evsil_bin, netns, tmp_path):
    out = tmp_path / "rt"
    r = run(evsil_bin, "accel-50", "--set", "cycle.duration_s=4", "--realtime", "--bus", "udp", "--out", str(out))
    s = summary(out)
    sent, logged = s["frames_sent"], s["frames_logged"]
    print(f"real time: sent {sent}, logged {logged}, jitter {s.get('tick_jitter_us')}, wall {s['wall_time_s']:.2f} s")
    assert s["mode"] == "realtime"
    assert sent["plant"] and sent["vcu"], "both nodes reported"
    assert logged["plant"] == sent["plant"] and logged["vcu"] == sent["vcu"]
    assert s["log_complete"] is True
    assert 3.9 < s["wall_time_s"] < 4.5, "4 s of scenario take 4 s of wall clock"
    assert s["tick_jitter_us"]["plant"] is not None
    assert r.returncode in (0, 1), r.stderr


def test_killing_a_node_fails_the_run_with_a_partial_result(evsil_bin, netns, tmp_path):
    out = tmp_path / "killed"
    p = subprocess.Popen(
        [str(evsil_bin), "run", "nedc", "--realtime", "--bus", "udp", "--out", str(out), "--quiet"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        # Wait until the VCU process is up and the run has been going a while.
        pid = None
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and pid is None:
            time.sleep(0.2)
            q = subprocess.run(["pgrep", "-f", f"evsil-ecu .*{out}"], capture_output=True, text=True)
            pids = [int(x) for x in q.stdout.split()]
            pid = pids[0] if pids else None
        assert pid, "evsil-ecu did not start"
        time.sleep(2.0)
        os.kill(pid, signal.SIGKILL)
        _, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 1, err
    assert "evsil-ecu was killed by signal 9 (SIGKILL)" in err, err
    # The partial result is there and says what happened.
    for f in ["bus.log", "trace.csv", "summary.json", "report.md", "plant.json"]:
        assert (out / f).is_file(), f"{f} missing"
    s = summary(out)
    assert 1.5 < s["sim_time_s"] < 20
    assert s["frames_sent"]["vcu"] is None, "a killed process writes no report"
    assert s["scenario_completed"] is False
    # A run that lost a process never passes, and the files say why.
    assert s["pass"] is False and s["interrupted"] is False, s
    assert s["failure"].startswith("evsil-ecu was killed by signal 9"), s["failure"]
    md = (out / "report.md").read_text()
    assert "Result: **FAIL**, the run did not complete" in md and "PASS" not in md, md
