"""The examples follow a drive cycle of any length (range-cltc's cycle.csv has some 359 000 rows).

examples/vcu-c read at most 20 000 rows and silently held the last one's speed after them (200 s of a
cycle at 10 ms rows); all three examples looked the target up with a scan from the cycle's first row, three
times a tick. Now the C example reads every row, and each looks up from where it last stopped.
"""

from __future__ import annotations

import csv
import pathlib
import subprocess
import sys

import pytest

from conftest import ROOT

sys.path.insert(0, str(ROOT / "harness"))
from evsil_harness import client  # noqa: E402

sys.path.insert(0, str(ROOT / "examples" / "vcu-python"))


def speed(t: float) -> float:
    """0 to 30 km/h in 20 s, 30 until 200 s, down to 10 km/h by 220 s, then 10."""
    if t < 20:
        return 1.5 * t
    if t < 200:
        return 30.0
    if t < 220:
        return 30.0 - (t - 200)
    return 10.0


@pytest.fixture(scope="module")
def long_cycle(tmp_path_factory) -> pathlib.Path:
    """230 s at 10 ms rows: 23 001 rows, past the 20 000 the C example used to read."""
    p = tmp_path_factory.mktemp("cycle") / "long.csv"
    p.write_text("time_s,speed_kmh\n" + "".join(f"{i / 100:.2f},{speed(i / 100):.4f}\n" for i in range(23001)))
    return p


VCUS = {"c": "examples/vcu-c/vcu", "rust": "target/release/vcu-rust"}


@pytest.mark.parametrize("vcu", list(VCUS))
def test_the_examples_follow_a_cycle_of_more_than_20000_rows(netns, tmp_path, long_cycle, vcu):
    if vcu == "c":
        r = subprocess.run(["make", "-s", "-C", str(ROOT / "examples" / "vcu-c")], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
    elif not (ROOT / VCUS[vcu]).is_file():
        pytest.skip("target/release/vcu-rust is not built (cargo build --release -p evsil-example-vcu-rust)")
    out = tmp_path / vcu
    r = subprocess.run([str(ROOT / "target/release/evsil"), "run", "nedc", "--set", f"cycle.path={long_cycle}",
                        "--bus", "udp:239.74.163.15:43215", "--out", str(out), "--quiet", "--vcu", VCUS[vcu]],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "does not follow the scenario's cycle" not in r.stderr, r.stderr
    with open(out / "trace.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 23001
    off = [(row["time_s"], row["target_speed_kmh"]) for row in rows
           if abs(float(row["target_speed_kmh"]) - speed(float(row["time_s"]))) > 0.006]
    assert not off, f"the VCU's target left the cycle: {off[:5]} ({len(off)} ticks)"


def test_the_c_example_refuses_a_cycle_it_cannot_follow(tmp_path):
    r = subprocess.run(["make", "-s", "-C", str(ROOT / "examples" / "vcu-c")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    bad = tmp_path / "back.csv"
    bad.write_text("time_s,speed_kmh\n0,0\n2,10\n1,5\n")
    r = subprocess.run([str(ROOT / VCUS["c"]), "--cycle", str(bad)], capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and f"{bad} line 4: the time goes back" in r.stderr, r.stderr
    r = subprocess.run([str(ROOT / VCUS["c"]), "--cycle", str(tmp_path / "none.csv")], capture_output=True,
                       text=True, timeout=30)
    assert r.returncode == 2 and "cannot read the drive cycle" in r.stderr and "No such file" in r.stderr, r.stderr


class Rows(list):
    """A cycle that counts the rows a look-up reads."""

    reads = 0

    def __getitem__(self, i):
        Rows.reads += 1
        return super().__getitem__(i)


def test_the_python_example_looks_up_from_where_it_last_stopped():
    """Its accel look-ups (now +- 0.5 s) scanned the cycle from its first row every tick: some 180 000 rows a
    look-up half way through range-cltc's cycle. The values are those of a scan from the start."""
    from vcu import PiVcu

    import bisect

    cycle = [(i * 0.5, (i * 7919 % 1000) / 10.0) for i in range(360_000)]  # 180 000 s at 0.5 s rows
    times = [r[0] for r in cycle]

    def scanned(t):  # what a scan from the first row finds: the first row i >= 1 at or after t
        i = bisect.bisect_left(times, t, 1)
        (t0, v0), (t1, v1) = cycle[i - 1], cycle[i]
        return v0 + (t - t0) / (t1 - t0) * (v1 - v0)

    node = PiVcu.__new__(PiVcu)  # the look-ups alone: no bus, no DBC
    node.cycle, node.hints = Rows(cycle), ([1], [1], [1])
    for k in range(9_000_000, 9_001_000):  # 1000 ticks from 90 000 s on
        now = k * 0.01
        Rows.reads = 0
        got = (node.target(now), node.target(now + 0.5, 1), node.target(now - 0.5, 2))
        if k > 9_000_000:  # the first look-ups find their place once
            assert Rows.reads < 30, f"{Rows.reads} rows read for one tick's look-ups at {now} s"
        assert got == tuple(scanned(t) for t in (now, now + 0.5, now - 0.5)), now


def test_interpolate_with_a_hint_gives_what_a_scan_from_the_start_gives():
    """Also backwards, and at repeated times (a step in the cycle), where the hint used to move to the later
    row of the step and give its speed."""
    import random

    rnd = random.Random(3)
    for _ in range(300):
        times = sorted(round(rnd.uniform(0, 20) * 2) / 2 for _ in range(rnd.randint(2, 60)))  # repeats likely
        rows = [(t, rnd.uniform(0, 100)) for t in times]
        hint = [1]
        for _ in range(100):
            t = round(rnd.uniform(-1, 22) * 2) / 2
            want = client.interpolate(rows, t)  # no hint: from the start
            assert client.interpolate(rows, t, hint) == want, (rows, t)
