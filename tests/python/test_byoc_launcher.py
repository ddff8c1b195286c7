"""A controller of the user's dies with the `evsil run` that started it (EVSIL_LAUNCHER_PID, docs/byoc.md),
as evsil's own nodes do: a real-time VCU left behind by a SIGKILLed launcher went on commanding the bus for
ever. Both examples run here in real time on a bus of their own, started by a shell that stands in for
`evsil run` (it names itself in EVSIL_LAUNCHER_PID) and then goes away.
"""

from __future__ import annotations

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest

from conftest import ROOT

PY_VCU = f"{sys.executable} examples/vcu-python/vcu.py"
VCUS = {"c": "examples/vcu-c/vcu", "py": PY_VCU}


@pytest.fixture(scope="module")
def built():
    r = subprocess.run(["make", "-s", "-C", str(ROOT / "examples" / "vcu-c")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def env_for(tmp_path: pathlib.Path, **extra) -> dict[str, str]:
    cycle = tmp_path / "cycle.csv"
    cycle.write_text("time_s,speed_kmh\n0,0\n10,30\n")
    env = {k: v for k, v in os.environ.items() if not k.startswith("EVSIL_")}
    env.update(EVSIL_BUS="udp:239.74.163.13:43213", EVSIL_MODE="realtime", EVSIL_CYCLE=str(cycle),
               EVSIL_REPORT=str(tmp_path / "vcu.json"), EVSIL_SESSION="0", PYTHONPATH=str(ROOT / "harness"))
    env.update(extra)
    return env


def gone(pid: int) -> bool:
    """True once `pid` has exited (a zombie nobody has reaped yet counts as gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] in ("Z", "X")
    except FileNotFoundError:
        return True


def wait_until(pred, what: str, limit_s: float = 30.0):
    """Polls `pred` (a liveness check, not a timing one: the limit only stops a test that would hang)."""
    end = time.monotonic() + limit_s
    while not pred():
        if time.monotonic() > end:
            pytest.fail(f"still waiting after {limit_s:.0f} s: {what}")
        time.sleep(0.05)


def text_of(log: pathlib.Path) -> str:
    return log.read_text() if log.exists() else ""


def report(tmp_path: pathlib.Path) -> dict | None:
    try:
        return json.loads((tmp_path / "vcu.json").read_text())
    except (FileNotFoundError, ValueError):
        return None


@pytest.mark.parametrize("vcu", list(VCUS))
def test_a_real_time_vcu_dies_with_its_launcher(built, netns, tmp_path, vcu):
    # The shell starts the VCU in the background, naming itself the launcher, and exits: the VCU's parent is gone.
    log = tmp_path / "vcu.log"
    r = subprocess.run(["sh", "-c", f'EVSIL_LAUNCHER_PID=$$ {VCUS[vcu]} >"{log}" 2>&1 </dev/null & echo $!; sleep 1'],
                       cwd=ROOT, env=env_for(tmp_path), capture_output=True, text=True, timeout=30)
    pid = int(r.stdout.split()[0])
    try:
        wait_until(lambda: gone(pid), f"the {vcu} VCU (pid {pid}) outlives its launcher")
    finally:
        if not gone(pid):
            os.kill(pid, signal.SIGKILL)
    rep = report(tmp_path)
    assert rep is not None and rep["exit_reason"] == "signal" and rep["ticks"] > 10, (rep, text_of(log)[-2000:])


@pytest.mark.parametrize("vcu", list(VCUS))
def test_a_vcu_whose_launcher_is_already_gone_stops_at_once(built, netns, tmp_path, vcu):
    r = subprocess.run(VCUS[vcu].split(), cwd=ROOT, env=env_for(tmp_path, EVSIL_LAUNCHER_PID="999999999"),
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2, r.stderr
    assert "the launcher (pid 999999999) is gone (parent now pid" in r.stderr, r.stderr
    rep = report(tmp_path)
    assert rep is not None and rep["exit_reason"].startswith("the launcher (pid 999999999) is gone"), rep


@pytest.mark.parametrize("vcu", list(VCUS))
def test_a_vcu_started_through_a_wrapper_is_told_it_dies_with_the_wrapper(built, netns, tmp_path, vcu):
    """A script between evsil run and the program (the launcher is its grandparent) is no reason to stop: the
    program runs, and says that it is tied to the script, not to evsil run."""
    log = tmp_path / "vcu.log"
    p = subprocess.Popen(["sh", "-c", f'{VCUS[vcu]} >"{log}" 2>&1 </dev/null & echo $!; wait'], cwd=ROOT,
                         env=env_for(tmp_path, EVSIL_LAUNCHER_PID=str(os.getpid())), stdout=subprocess.PIPE, text=True)
    assert p.stdout is not None
    pid = int(p.stdout.readline())
    try:
        wait_until(lambda: "not by it directly" in text_of(log) or gone(pid), "the wrapper warning")
        text = text_of(log)
        assert f"through pid {p.pid}, not by it directly: this program dies with pid {p.pid}" in text, text
        assert not gone(pid), text[-2000:]
        os.kill(pid, signal.SIGTERM)
        wait_until(lambda: gone(pid), "the VCU stops on SIGTERM")
        p.wait(timeout=30)
    finally:
        if not gone(pid):
            os.kill(pid, signal.SIGKILL)
        p.kill()
    rep = report(tmp_path)
    assert rep is not None and rep["exit_reason"] == "signal", rep
