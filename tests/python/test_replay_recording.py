"""Recording and regression replay with the real node processes on the UDP bus
(inside scripts/netns-run):

- the recorder loses nothing: every frame the nodes and the recorder sent is
  in bus.log; `evsil dump --log` keeps every frame of a python-can burst;
- the logs open in python-can, can-utils (log2asc; canplayer and
  candump on vcan0 in tests/vm/test_vm_canutils.py) and `cantools decode` with the project's DBC;
- lockstep runs (accel-50, NEDC) replay exactly through `evsil replay ecu`
  and `evsil replay plant`, counters and CRCs included;
- a real-time run replays (every tick at the time it ran live; receive
  races resolved), and a remaining difference starts at a timing anomaly.
"""

from __future__ import annotations

import json
import pathlib
import re
import shutil
import subprocess
import time

import can
import pytest

from conftest import DBC_PATH, ROOT, candump_frame, in_private_netns

HELLO = "701#FFFFFFFF"


def evsil_run(evsil_bin, *args, timeout=180):
    return subprocess.run(
        [str(evsil_bin), "run", *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )


def replay(evsil_bin, *args, timeout=120):
    r = subprocess.run(
        [str(evsil_bin), "replay", *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )
    assert "panicked" not in r.stderr, r.stderr
    return r


def log_frames(log: pathlib.Path) -> list[tuple[str, str]]:
    """(timestamp, ID#DATA) of every line."""
    out = []
    for line in log.read_text().splitlines():
        ts, _iface, frame = line.split()
        out.append((ts, frame))
    return out


@pytest.fixture(scope="module")
def lockstep_run(evsil_bin, tmp_path_factory):
    """accel-50 in lockstep over the UDP bus: the run directory."""
    if not in_private_netns():
        pytest.skip("needs the private network namespace of scripts/netns-run")
    out = tmp_path_factory.mktemp("replay") / "accel-50"
    r = evsil_run(evsil_bin, "accel-50", "--bus", "udp", "--out", str(out), "--quiet")
    assert r.returncode == 0, r.stderr
    return out


def test_the_recorder_loses_nothing(lockstep_run):
    plant = json.loads((lockstep_run / "plant.json").read_text())
    vcu = json.loads((lockstep_run / "vcu.json").read_text())
    frames = log_frames(lockstep_run / "bus.log")
    recorder_acks = sum(1 for _, f in frames if f.startswith("702#"))
    print(
        f"bus.log: {len(frames)} frames = plant {plant['frames_sent']} + VCU {vcu['frames_sent']}"
        f" + recorder acks {recorder_acks}"
    )
    assert len(frames) == plant["frames_sent"] + vcu["frames_sent"] + recorder_acks
    assert plant["send_errors"] == 0 and vcu["send_errors"] == 0
    # Each side's count, by sender: plant IDs 0x120..0x140, 0x700, 0x710.., VCU 0x0A0..0x0A3, 0x701, 0x730...
    vcu_ids = ("0A0#", "0A1#", "0A2#", "0A3#", "701#", "730#", "731#")
    assert sum(1 for _, f in frames if f.startswith(vcu_ids)) == vcu["frames_sent"]
    summary = json.loads((lockstep_run / "summary.json").read_text())
    assert summary["log_complete"] is True


def test_dump_records_every_frame_of_a_burst(evsil, pycan_bus, tmp_path):
    log = tmp_path / "burst.log"
    n = 3000
    dump = evsil.start_dump("--bus", "udp", "--log", str(log), "--count", str(n), "--duration", "20", "--quiet")
    sent = []
    for i in range(n):
        m = can.Message(arbitration_id=0x100 + i % 0x600, is_extended_id=False, data=i.to_bytes(4, "little"))
        pycan_bus.send(m)
        sent.append(candump_frame(m))
    _, err, code = evsil.finish(dump, timeout=20)
    assert code == 0, err
    assert f"{n} frames received" in err, err
    got = [f for _, f in log_frames(log)]
    assert got == sent


def test_python_can_reads_the_runs_log(lockstep_run):
    frames = log_frames(lockstep_run / "bus.log")
    msgs = list(can.LogReader(str(lockstep_run / "bus.log")))
    assert len(msgs) == len(frames)
    assert [candump_frame(m) for m in msgs] == [f for _, f in frames]
    ts = [float(t.strip("()")) for t, _ in frames]
    assert all(abs(m.timestamp - t) < 1e-6 for m, t in zip(msgs, ts))


@pytest.mark.skipif(not shutil.which("log2asc"), reason="can-utils log2asc is not installed (scripts/setup.sh)")
def test_log2asc_converts_the_runs_log(lockstep_run, tmp_path):
    asc = tmp_path / "bus.asc"
    r = subprocess.run(
        ["log2asc", "-I", str(lockstep_run / "bus.log"), "-O", str(asc), "vcan0"],
        capture_output=True, text=True, timeout=30,
    )
    assert r.returncode == 0, r.stderr
    frames = log_frames(lockstep_run / "bus.log")
    msgs = list(can.ASCReader(str(asc)))
    assert [candump_frame(m) for m in msgs] == [f for _, f in frames]


def test_cantools_decodes_the_runs_log(lockstep_run, evsil, dbc):
    log = lockstep_run / "bus.log"
    cantools = pathlib.Path(__file__).resolve().parents[2] / ".venv" / "bin" / "cantools"
    exe = str(cantools) if cantools.exists() else "cantools"
    r = subprocess.run(
        [exe, "decode", "--single-line", str(DBC_PATH)], input=log.read_text(), capture_output=True, text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    frames = log_frames(log)
    assert len(lines) == len(frames)
    esc = [l for l in lines if "ESC_State(" in l]
    assert len(esc) == sum(1 for _, f in frames if f.startswith("140#"))
    # The last vehicle speed as cantools decodes it, and as evsil does.
    speed = float(re.search(r"VehicleSpeed: ([-\d.]+) km/h", esc[-1]).group(1))
    last = [f for _, f in frames if f.startswith("140#")][-1]
    ours = dbc.decode_message(0x140, bytes.fromhex(last.split("#")[1]))["VehicleSpeed"]
    assert abs(speed - ours) < 1e-9
    d = evsil.run("dump", "--from", str(log), "--decode", "--id", "140", timeout=60)
    assert d.returncode == 0, d.stderr
    evsil_speed = float(re.findall(r"VehicleSpeed: ([-\d.]+) km/h", d.stdout)[-1])
    assert abs(evsil_speed - speed) < 1e-9, (evsil_speed, speed)


def check_exact(evsil_bin, log: pathlib.Path):
    for node in ("ecu", "plant"):
        r = replay(evsil_bin, node, str(log), "--bookkeeping")
        print(r.stdout)
        assert r.returncode == 0, r.stdout + r.stderr
        assert "every one identical to the log" in r.stdout, r.stdout
        assert "index from SIL_Tick" in r.stdout and "repaired 0" in r.stdout


def test_lockstep_accel_50_replays_exactly(evsil_bin, lockstep_run):
    check_exact(evsil_bin, lockstep_run / "bus.log")


def test_lockstep_nedc_replays_exactly(evsil_bin, netns, tmp_path):
    out = tmp_path / "nedc"
    r = evsil_run(evsil_bin, "nedc", "--bus", "udp", "--out", str(out), "--quiet")
    assert r.returncode == 0, r.stderr
    started = time.monotonic()
    check_exact(evsil_bin, out / "bus.log")
    print(f"NEDC (118001 ticks) replayed through both nodes in {time.monotonic() - started:.2f} s")


def test_a_real_time_run_replays(evsil_bin, netns, tmp_path):
    """A ramp target (changing every tick): a VCU tick replayed at the wrong
    `now` shows in VCU_Status.TargetSpeed."""
    (tmp_path / "ramp.csv").write_text("time_s,speed_kmh\n0,0\n1,12\n2,24\n3,36\n4,48\n")
    scenario = tmp_path / "ramp.toml"
    scenario.write_text('name = "ramp"\nduration = 3.0\n[cycle]\npath = "ramp.csv"\n[driver]\nkp = 5.0\nki = 0.5\n')
    out = tmp_path / "rt"
    r = evsil_run(evsil_bin, str(scenario), "--realtime", "--bus", "udp", "--out", str(out), "--quiet")
    assert r.returncode in (0, 1), r.stderr
    assert "FAILED" not in r.stderr, r.stderr
    vcu = json.loads((out / "vcu.json").read_text())
    print(f"\nreal-time run: VCU {vcu['ticks']} ticks, {vcu['deadline_misses']} deadline misses, "
          f"lateness p99 {vcu['tick_lateness_us']['p99']} us")
    for node in ("ecu", "plant"):
        res = replay(evsil_bin, node, str(out / "bus.log"), "--bookkeeping")
        print(res.stdout)
        assert res.returncode in (0, 1), res.stderr
        ticks = int(re.search(r"ticks\s+(\d+) replayed", res.stdout).group(1))
        assert ticks >= 200, res.stdout
        assert "repaired 0" in res.stdout, res.stdout
        if res.returncode == 1:
            # The first difference is explained by a timing anomaly the log shows
            # (the nodes integrate: once different, they stay different).
            assert "the log shows a timing anomaly at tick" in res.stdout, res.stdout
        # The VCU ran at the time it ran live: its target speed matches everywhere.
        assert "VCU_Status.TargetSpeed" not in res.stdout, res.stdout
