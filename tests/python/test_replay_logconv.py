"""scripts/logconv.py: candump <-> Vector ASC <-> BLF through python-can, and
the replay commands on the converted logs. Needs no network namespace."""

from __future__ import annotations

import subprocess
import sys

import can
import pytest

from conftest import ROOT, candump_frame

LOGCONV = ROOT / "scripts" / "logconv.py"


def logconv(src, dst):
    return subprocess.run([sys.executable, str(LOGCONV), str(src), str(dst)], capture_output=True, text=True,
                          timeout=120)


def lines(log) -> list[tuple[str, str]]:
    out = []
    for l in log.read_text().splitlines():
        ts, _iface, frame, *_direction = l.split()
        out.append((ts, frame))
    return out


@pytest.fixture(scope="module")
def run_dir(evsil_bin, tmp_path_factory):
    out = tmp_path_factory.mktemp("logconv") / "accel-50"
    r = subprocess.run(
        [str(evsil_bin), "run", "accel-50", "--bus", "mem", "--out", str(out), "--quiet"],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )
    assert r.returncode == 0, r.stderr
    return out


def test_log_to_asc_to_blf_to_log_keeps_every_frame_and_replays(evsil_bin, run_dir, tmp_path):
    src = run_dir / "bus.log"
    n = len(src.read_text().splitlines())
    chain = [src, tmp_path / "bus.asc", tmp_path / "bus.blf", tmp_path / "back.log"]
    for a, b in zip(chain, chain[1:]):
        r = logconv(a, b)
        assert r.returncode == 0, r.stderr
        assert f"{n} frames converted, {a} -> {b}" in r.stdout, r.stdout
    # Same frames, same timestamps to the microsecond (the interface comes back as can0).
    assert lines(chain[-1]) == lines(src)
    for node in ("ecu", "plant"):
        r = subprocess.run(
            [str(evsil_bin), "replay", node, str(chain[-1]), "--scenario", str(run_dir / "scenario.toml"),
             "--bookkeeping"],
            capture_output=True, text=True, timeout=60,
        )
        print(r.stdout)
        assert r.returncode == 0, r.stdout + r.stderr
        assert "every one identical to the log" in r.stdout


#: One of each kind, as candump -l (and evsil) write them; the last one goes back in time.
KINDS = """\
(1700000000.000001) vcan0 120#0001020304050607
(1700000000.000002) vcan0 7FF#
(1700000000.010000) vcan0 1ABCDEF0#1122
(1700000000.020000) vcan0 123#R4
(1700000000.030000) vcan0 18DAF110#R8
(1700000000.040000) vcan0 123#R
(1700000001.999999) vcan0 20000004#0004000000000000
(1700000001.500000) vcan0 130#FF
"""


@pytest.mark.parametrize("fmt", ["asc", "blf"])
def test_ids_flags_dlc_data_and_times_survive(tmp_path, fmt):
    src = tmp_path / "in.log"
    src.write_text(KINDS)
    mid, back = tmp_path / f"mid.{fmt}", tmp_path / "back.log"
    r = logconv(src, mid)
    assert r.returncode == 0 and "8 frames converted" in r.stdout and "1 with timestamps that go backwards" in r.stdout, (
        r.stdout + r.stderr
    )
    r = logconv(mid, back)
    assert r.returncode == 0, r.stderr
    want = [(t, f) for t, f in lines(src)]
    got = lines(back)
    assert [t for t, _ in got] == [t for t, _ in want], "timestamps to the microsecond, also backwards ones"
    if fmt == "blf":
        assert got == want
    else:
        # ASC (as python-can writes it) keeps that there was an error frame, not its class and details.
        assert got[:6] == want[:6] and got[7] == want[7]
        assert got[6][1].startswith("20000000#")
    # The converted log reads back in python-can as the original does.
    assert len(list(can.LogReader(str(back)))) == 8


def test_candump_to_candump_is_byte_exact(tmp_path):
    src = tmp_path / "in.log"
    src.write_text(KINDS)
    back = tmp_path / "copy.log"
    assert logconv(src, back).returncode == 0
    assert back.read_text() == KINDS


def test_bad_input_is_reported(tmp_path):
    bad = tmp_path / "bad.log"
    bad.write_text("(1700000000.000000) vcan0 120#01\nthis is not a frame\n")
    r = logconv(bad, tmp_path / "out.asc")
    assert r.returncode == 1
    assert "unreadable after 1 frames" in r.stderr, r.stderr
    r = logconv(bad, tmp_path / "out.xyz")
    assert r.returncode == 2 and "cannot write .xyz" in r.stderr, r.stderr
    r = logconv(tmp_path / "missing.log", tmp_path / "out.asc")
    assert r.returncode == 2 and "no such file" in r.stderr
    r = logconv(bad, bad)
    assert r.returncode == 2 and "same file" in r.stderr
