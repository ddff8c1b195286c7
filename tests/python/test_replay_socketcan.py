"""CAN logs on a real SocketCAN interface (vcan0): can-utils' canplayer plays a
run's log and `evsil dump` records it; `evsil replay bus` plays it and
can-utils' candump records it. Both record every frame, in order.

Needs can-utils and a vcan0 interface that is up: run inside the VM,

    scripts/vm-test.sh -- .venv/bin/python -m pytest -q tests/python/test_replay_socketcan.py

and skipped elsewhere.
"""

from __future__ import annotations

import pathlib
import shutil
import subprocess
import time

import pytest

from conftest import ROOT

pytestmark = pytest.mark.skipif(
    not (shutil.which("canplayer") and shutil.which("candump") and pathlib.Path("/sys/class/net/vcan0").exists()),
    reason="needs can-utils and a vcan0 interface (run inside scripts/vm-test.sh)",
)


@pytest.fixture(scope="module")
def two_second_log(evsil_bin, tmp_path_factory) -> pathlib.Path:
    """The first 2 s of an in-process accel-50 run's bus.log."""
    out = tmp_path_factory.mktemp("socketcan") / "run"
    r = subprocess.run(
        [str(evsil_bin), "run", "accel-50", "--bus", "mem", "--out", str(out), "--quiet"],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )
    assert r.returncode == 0, r.stderr
    lines = (out / "bus.log").read_text().splitlines()
    first = float(lines[0].split()[0].strip("()"))
    keep = [l for l in lines if float(l.split()[0].strip("()")) - first < 2.0]
    log = out / "two-seconds.log"
    log.write_text("\n".join(keep) + "\n")
    return log


def frames(text: str) -> list[str]:
    return [l.split()[2] for l in text.splitlines() if l.strip()]


def test_canplayer_plays_a_run_log_and_evsil_records_it(evsil, two_second_log, tmp_path):
    want = frames(two_second_log.read_text())
    out = tmp_path / "played.log"
    dump = evsil.start_dump("--bus", "socketcan:vcan0", "--log", str(out), "--count", str(len(want)),
                            "--duration", "30", "--quiet")
    r = subprocess.run(["canplayer", "-I", str(two_second_log), "vcan0=vcan0"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    _, err, code = evsil.finish(dump, timeout=30)
    assert code == 0, err
    assert frames(out.read_text()) == want


def test_evsil_plays_a_run_log_and_candump_records_it(evsil_bin, two_second_log, tmp_path):
    want = frames(two_second_log.read_text())
    out = tmp_path / "candump.log"
    with out.open("w") as f:
        dump = subprocess.Popen(["candump", "-L", "-n", str(len(want)), "vcan0"], stdout=f, stderr=subprocess.PIPE)
        time.sleep(0.3)
        r = subprocess.run([str(evsil_bin), "replay", "bus", str(two_second_log), "--bus", "socketcan:vcan0", "--rt"],
                           capture_output=True, text=True, timeout=30)
        print(r.stdout)
        assert r.returncode == 0, r.stdout + r.stderr
        dump.wait(timeout=10)
    assert frames(out.read_text()) == want
