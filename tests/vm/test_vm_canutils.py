"""can-utils and evsil on one vcan: cansend -> ``evsil dump``, canplayer -> ``evsil dump --log``.

``evsil replay bus`` -> candump. (candump recording a run and ``evsil replay ecu`` on that log: test_vm_run.py.)

Requirements:
- every frame ``cansend`` puts on vcan0 (standard, extended, empty, remote, error) is printed by
  ``evsil dump --bus socketcan:vcan0`` exactly as ``candump -L`` prints it, in order;
- ``canplayer`` plays an evsil log onto vcan0 and evsil's recorder receives the same frames
  (IDs and data) in the same order, paced like the log;
- ``evsil replay bus --bus socketcan:vcan0`` plays a log that ``candump -L`` records with the same
  frames in the same order, paced like the log.
"""

from __future__ import annotations

import re
import statistics
import time

import vmlib
from vmlib import Background, Candump, figure, read_lines, run, tool

#: What cansend sends, and how candump -L / evsil dump print it.
CANSEND = [
    ("5A1#DEADBEEF", "5A1#DEADBEEF"),
    ("15A10001#0102030405060708", "15A10001#0102030405060708"),
    ("5A2#", "5A2#"),
    ("5A3#R", "5A3#R"),
    ("15A10002#R", "15A10002#R"),
    ("5A4#11.22.33", "5A4#112233"),
    # An error frame (CAN_ERR_FLAG in the ID): CAN_ERR_CRTL, "RX buffer overflow".
    ("20000004#0001000000000000", "20000004#0001000000000000"),
]


def test_cansend_frames_reach_evsil_dump_as_candump_prints_them(evsil, tmp_path):
    n = len(CANSEND)
    cd = Candump(vmlib.VCU_IFACE, tmp_path / "candump.log", errors=True)
    try:
        with Background([evsil, "dump", "--bus", f"socketcan:{vmlib.VCU_IFACE}", "-n", n],
                        tmp_path / "dump.out") as dump:
            dump.wait_for("listening on")
            for frame, _ in CANSEND:
                run([tool("cansend"), vmlib.VCU_IFACE, frame], tmp_path, "cansend").check()
            assert dump.p.wait(30) == 0, dump.stderr()
    finally:
        cd.stop()
    ours = read_lines(tmp_path / "dump.out")
    theirs = read_lines(tmp_path / "candump.log")
    want = [w for _, w in CANSEND]
    assert [ln.frame for ln in ours] == want, ours
    assert [ln.frame for ln in theirs] == want, theirs
    assert {ln.iface for ln in ours} == {vmlib.VCU_IFACE}
    # The same kernel receive time (candump truncates to microseconds, evsil rounds).
    assert all(abs(a.t - b.t) <= 1.5e-6 for a, b in zip(ours, theirs)), list(zip(ours, theirs))
    stats = dump.stderr()
    assert f"{n} frames received (count reached)" in stats and "malformed 0" in stats, stats


def test_canplayer_plays_an_evsil_log_that_evsil_records_identically(evsil, tmp_path):
    # An evsil log: 3 s of the filters scenario in process (the same frames as lockstep).
    scenario = vmlib.ROOT / "tests" / "vm" / "scenarios" / "filters-4s.toml"
    run([evsil, "run", scenario, "--bus", "mem", "--set", "duration=3", "--out", tmp_path / "src", "-q"],
        tmp_path, "evsil-run").check()
    src = read_lines(tmp_path / "src" / "bus.log")
    assert len(src) > 2500 and {ln.iface for ln in src} == {"vcan0"}
    with Background([evsil, "dump", "--bus", f"socketcan:{vmlib.VCU_IFACE}", "--log", tmp_path / "got.log",
                     "--quiet"], tmp_path / "dump.out") as dump:
        dump.wait_for("listening on")
        played = run([tool("canplayer"), "-I", tmp_path / "src" / "bus.log", f"{vmlib.VCU_IFACE}=vcan0"],
                     tmp_path, "canplayer", timeout=60).check()
        assert dump.stop(timeout=15) == 0, dump.stderr()
    got = read_lines(tmp_path / "got.log")
    assert [ln.frame for ln in got] == [ln.frame for ln in src], vmlib.first_difference(
        [ln.frame for ln in got], [ln.frame for ln in src])
    m = re.search(r"(\d+) frames received", dump.stderr())
    assert m and int(m.group(1)) == len(src), dump.stderr()
    # Paced like the log: the tick markers' spacing, played vs recorded.
    def ticks(lines):
        return [ln.t for ln in lines if ln.frame.startswith("700#")]
    a, b = ticks(src), ticks(got)
    errs = [abs((y1 - y0) - (x1 - x0)) * 1e3 for x0, x1, y0, y1 in zip(a, a[1:], b, b[1:])]
    span = (b[-1] - b[0]) / (a[-1] - a[0])
    figure("canplayer", "play time / log time", round(span, 4), "", f"{len(src)} frames in {played.seconds:.1f} s")
    figure("canplayer", "tick spacing error median / max", f"{statistics.median(errs):.2f} / {max(errs):.2f}", "ms")
    assert 0.95 <= span <= 1.25, f"canplayer took {span:.3f} times the log's duration"


def test_evsil_replay_bus_plays_a_log_that_candump_records_identically(evsil, tmp_path):
    # `evsil replay bus` onto vcan0 (absolute deadlines, --rt): candump gets every frame, in order,
    # paced like the log.
    scenario = vmlib.ROOT / "tests" / "vm" / "scenarios" / "filters-4s.toml"
    run([evsil, "run", scenario, "--bus", "mem", "--set", "duration=2", "--out", tmp_path / "src", "-q"],
        tmp_path, "evsil-run").check()
    src = read_lines(tmp_path / "src" / "bus.log")
    assert len(src) > 1500
    cd = Candump(vmlib.VCU_IFACE, tmp_path / "candump.log")
    try:
        played = run([evsil, "replay", "bus", tmp_path / "src" / "bus.log", "--bus",
                      f"socketcan:{vmlib.VCU_IFACE}", "--rt"], tmp_path, "replay-bus", timeout=60).check()
        time.sleep(0.5)
    finally:
        cd.stop()
    got = read_lines(tmp_path / "candump.log")
    assert [ln.frame for ln in got] == [ln.frame for ln in src], vmlib.first_difference(
        [ln.frame for ln in got], [ln.frame for ln in src])
    a = [ln.t for ln in src if ln.frame.startswith("700#")]
    b = [ln.t for ln in got if ln.frame.startswith("700#")]
    span = (b[-1] - b[0]) / (a[-1] - a[0])
    figure("replay bus", "play time / log time", round(span, 4), "", f"{len(src)} frames in {played.seconds:.1f} s")
    assert 0.98 <= span <= 1.1, f"evsil replay bus took {span:.3f} times the log's duration"
