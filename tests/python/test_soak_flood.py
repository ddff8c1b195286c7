"""Soak (issue 19): 10 lockstep and 3 real-time runs back to back while a
python-can flooder sends random frames on every ID of the bus.

- every lockstep run gives the results of a quiet run (trace.csv byte for
  byte, summary.json apart from the fields that describe the run or count the
  flood), and its log minus the frames on the ``foreign`` channel is the
  quiet run's log;
- every real-time run ends on its own (the flood reaches the nodes there, as
  faults do: the verdict may be a fail, but it says so and the files are
  complete);
- after each run no evsil-plant or evsil-ecu process of the run is left.

Runs inside scripts/netns-run (python-can's UDP bus joins on every interface).
"""

from __future__ import annotations

import json
import os
import pathlib
import random
import subprocess
import threading
import time

import can
import pytest

from conftest import ROOT, UDP_GROUP, UDP_PORT

#: Fields of summary.json that describe the run (evsil_report::summary::RUN_DESCRIPTION), or count the flood.
NOT_RESULTS = {"evsil", "mode", "bus", "wall_time_s", "engine_time_s", "tick_jitter_us", "frames_protocol", "recorder",
               "peer_reordered", "frames_outside_run", "foreign_dropped"}
TIMING = ("701#FFFFFFFF", "702#")  # start-up announcements and recorder acks: their number depends on timing


class Flooder(threading.Thread):
    """Random frames (any ID, any length, any data) on the default UDP bus."""

    def __init__(self, rate: int = 2000):
        super().__init__(daemon=True)
        self.rate, self.sent, self.stop_flag = rate, 0, threading.Event()
        self.rng = random.Random(19)

    def run(self):
        with can.Bus(interface="udp_multicast", channel=UDP_GROUP, port=UDP_PORT, receive_own_messages=False) as bus:
            burst = max(1, self.rate // 100)
            while not self.stop_flag.is_set():
                for _ in range(burst):
                    n = self.rng.randrange(9)
                    msg = can.Message(
                        arbitration_id=self.rng.randrange(0x800),
                        is_extended_id=False,
                        data=bytes(self.rng.randrange(256) for _ in range(n)),
                    )
                    try:
                        bus.send(msg)
                        self.sent += 1
                    except can.CanError:
                        pass
                time.sleep(0.01)

    def stop(self):
        self.stop_flag.set()
        self.join(5)


def evsil_run(evsil_bin, out: pathlib.Path, *args: str, timeout: int = 180) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(evsil_bin), "run", *args, "--bus", "udp", "--out", str(out), "--quiet"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def run_frames(log: pathlib.Path) -> tuple[list[str], int]:
    frames, foreign = [], 0
    for line in log.read_text().splitlines():
        parts = line.split()
        if len(parts) != 3:
            continue
        if parts[1] == "foreign":
            foreign += 1
        elif not parts[2].startswith(TIMING):
            frames.append(parts[2])
    return frames, foreign


def node_processes(run_dir: pathlib.Path) -> list[str]:
    """Command lines of the evsil node processes of the run in `run_dir` still alive."""
    found = []
    for p in pathlib.Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            cmd = (p / "cmdline").read_bytes().split(b"\0")
            stat = (p / "stat").read_text()
        except OSError:
            continue
        if cmd and os.path.basename(cmd[0].decode(errors="replace")) in ("evsil-plant", "evsil-ecu"):
            line = " ".join(c.decode(errors="replace") for c in cmd)
            if ") Z " not in stat and str(run_dir) in line:  # a zombie is already dead
                found.append(line)
    return found


def summary(out: pathlib.Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def test_lockstep_and_realtime_runs_survive_a_flood_of_random_frames(evsil_bin, netns, tmp_path):
    scenario = ["accel-50"]
    quiet = tmp_path / "quiet"
    r = evsil_run(evsil_bin, quiet, *scenario)
    assert r.returncode == 0, r.stderr
    q_frames, q_foreign = run_frames(quiet / "bus.log")
    assert q_foreign == 0
    q_summary = summary(quiet)
    q_trace = (quiet / "trace.csv").read_bytes()

    flooder = Flooder()
    flooder.start()
    try:
        time.sleep(0.3)
        for i in range(10):
            out = tmp_path / f"lockstep{i}"
            r = evsil_run(evsil_bin, out, *scenario)
            assert r.returncode == 0, f"lockstep run {i} under the flood: {r.stderr[-3000:]}"
            assert (out / "trace.csv").read_bytes() == q_trace, f"run {i}: trace.csv differs under the flood"
            s = summary(out)
            for k, v in q_summary.items():
                if k not in NOT_RESULTS:
                    assert s[k] == v, f"run {i}: summary.json {k}: quiet {v!r}, flooded {s[k]!r}"
            f_frames, f_foreign = run_frames(out / "bus.log")
            first = next((j for j, (x, y) in enumerate(zip(q_frames, f_frames)) if x != y), None)
            assert first is None and len(q_frames) == len(f_frames), (
                f"run {i}: log minus foreign frames differs at {first}"
            )
            assert f_foreign > 0 and s["frames_outside_run"] == f_foreign, (f_foreign, s["frames_outside_run"])
            assert node_processes(out) == [], f"run {i} left processes: {node_processes(out)}"
            print(
                f"lockstep {i}: {f_foreign} foreign frames logged, nodes dropped {s['foreign_dropped']}; "
                f"results unchanged ({s['wall_time_s']:.1f} s)"
            )
        for i in range(3):
            out = tmp_path / f"realtime{i}"
            r = evsil_run(evsil_bin, out, "accel-50", "--set", "duration=4", "--realtime")
            # The flood reaches the nodes in real time (E2E rejects it, a sequence error
            # may put the VCU in its safe state): pass or fail, the run must end and say so.
            assert r.returncode in (0, 1), f"real-time run {i}: {r.stderr[-3000:]}"
            s = summary(out)
            # Ended on its own at the scenario's end (ticks a stalled machine skipped are not rows).
            assert s["scenario_completed"] and s["sim_time_s"] >= 3.9, (s["scenario_completed"], s["sim_time_s"])
            assert s["pass"] == (r.returncode == 0), (s["pass"], r.returncode)
            assert node_processes(out) == [], f"real-time run {i} left processes: {node_processes(out)}"
            rejected = s["e2e_rejected"]
            print(f"realtime {i}: exit {r.returncode}, E2E rejected {rejected}, pass {s['pass']}")
    finally:
        flooder.stop()
    assert flooder.sent > 10_000, flooder.sent
    print(f"flooder sent {flooder.sent} frames")
