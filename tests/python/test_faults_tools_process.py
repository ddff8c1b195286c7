"""freeze.py and kill.py, on processes these tests start themselves (never on anything else).

* PIDs <= 1 are refused before any signal is sent (``os.kill(-1, SIGKILL)`` as root kills every process):
  checked with ``os.kill`` replaced by a recorder, never for real;
* a PID that does not exist, or a process that is not an evsil node, is refused (exit 2) unless --force;
* freeze.py never leaves its target stopped: a bad --duration is refused before the SIGSTOP, and
  SIGINT / SIGTERM / SIGHUP to freeze.py continue the target first;
* kill.py's own options after the PID are its own (``--restart-after`` was swallowed into the command),
  and the command is checked before anything is killed.

A stand-in evsil node: ``sleep`` started through a symlink named ``evsil-standin`` (its /proc comm).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from conftest import ROOT, wait_until
from evsil_harness import faults

FAULTS = ROOT / "scripts" / "faults"
#: The real os.kill, for the fixtures' clean-up while a test has replaced it (only on their own children).
REAL_KILL = os.kill


def script(name, *args, timeout=30):
    return subprocess.run([sys.executable, str(FAULTS / f"{name}.py"), *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, stdin=subprocess.DEVNULL)


def state(pid: int) -> str:
    """The process state letter of /proc/PID/stat (T: stopped)."""
    with open(f"/proc/{pid}/stat") as f:
        return f.read().rsplit(")", 1)[1].split()[0]


@pytest.fixture
def standin(tmp_path):
    """A process of this test named like an evsil node; killed at teardown."""
    exe = tmp_path / "evsil-standin"
    exe.symlink_to("/bin/sleep")
    p = subprocess.Popen([str(exe), "60"])
    try:
        assert wait_until(lambda: open(f"/proc/{p.pid}/comm").read().strip() == "evsil-standin")
        yield p
    finally:
        if p.poll() is None:
            REAL_KILL(p.pid, signal.SIGCONT)
            REAL_KILL(p.pid, signal.SIGKILL)
        p.wait(timeout=5)


@pytest.fixture
def other():
    """A process of this test that is not an evsil node."""
    p = subprocess.Popen(["sleep", "60"])
    try:
        yield p
    finally:
        p.kill()
        p.wait(timeout=5)


@pytest.fixture
def no_signals(monkeypatch):
    """os.kill replaced: a signal that would really be sent fails the test (signal 0 sends none and is
    answered: only whether the process exists)."""
    sent = []

    def fake(pid, sig):
        if sig == 0:
            return REAL_KILL(pid, 0)
        sent.append((pid, sig))
        raise AssertionError(f"os.kill({pid}, {sig}) would have been sent")

    monkeypatch.setattr(os, "kill", fake)
    return sent


@pytest.mark.parametrize("pid", [-1, 0, 1, -4242])
def test_pids_up_to_1_are_refused_before_any_signal(no_signals, pid, capsys):
    for call in (lambda: faults.kill(pid), lambda: faults.kill(pid, force=True),
                 lambda: faults.freeze(pid, 0.1), lambda: faults.freeze(pid, 0.1, force=True)):
        with pytest.raises(faults.TargetError, match=f"PID {pid}: refused"):
            call()
    for main, extra in ((faults.main_kill, []), (faults.main_freeze, []), (faults.main_kill, ["--force"]),
                        (faults.main_freeze, ["--force"]), (faults.main_kill, ["--", "true"])):
        with pytest.raises(SystemExit) as e:
            main([str(pid), *extra])
        assert e.value.code == 2
        assert f"PID {pid}: refused" in capsys.readouterr().err
    assert no_signals == []


def test_a_bad_duration_is_refused_before_the_sigstop(no_signals, standin, capsys):
    for d in ("-1", "0", "nan", "inf", "1e300", "x"):
        with pytest.raises(SystemExit) as e:
            faults.main_freeze([str(standin.pid), "--duration", d])
        assert e.value.code == 2 and "--duration" in capsys.readouterr().err
    for d in (-1, 0, float("nan"), float("inf"), 1e300):
        with pytest.raises(ValueError, match="duration"):
            faults.freeze(standin.pid, d)
    assert no_signals == []


def test_a_process_that_is_not_an_evsil_node_is_refused_unless_forced(other):
    for name, args in (("freeze", ["--duration", "0.2"]), ("kill", [])):
        r = script(name, other.pid, *args)
        assert r.returncode == 2 and "is not an evsil node" in r.stderr and "--force" in r.stderr, r.stderr
    assert other.poll() is None and state(other.pid) != "T"
    r = script("freeze", other.pid, "--duration", "0.2", "--force")
    assert r.returncode == 0 and json.loads(r.stdout.splitlines()[-1])["pid"] == other.pid, r.stderr
    assert state(other.pid) != "T"


def test_a_pid_that_does_not_exist_is_refused(tmp_path):
    p = subprocess.Popen(["true"])
    p.wait()  # reaped: the PID names no process (unless reused, and then it is not an evsil node)
    for name in ("freeze", "kill"):
        r = script(name, p.pid)
        assert r.returncode == 2, r.stderr
        assert "no such process" in r.stderr or "not an evsil node" in r.stderr, r.stderr
    r = script("kill", "12x")
    assert r.returncode == 2 and "give a process ID" in r.stderr
    # Past what a PID can be (an OverflowError of os.kill, exit 1): refused as a usage error.
    for name in ("freeze", "kill"):
        r = script(name, 99999999999)
        assert r.returncode == 2 and "PID 99999999999: no such process" in r.stderr, r.stderr
    with pytest.raises(faults.TargetError, match="no such process"):
        faults.check_target(1 << 70)


def test_freeze_stops_and_continues_an_evsil_node(standin):
    p = subprocess.Popen([sys.executable, str(FAULTS / "freeze.py"), str(standin.pid), "--duration", "0.6"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert wait_until(lambda: state(standin.pid) == "T", timeout=10)
    out, err = p.communicate(timeout=10)
    assert p.returncode == 0, err
    assert state(standin.pid) != "T"
    d = json.loads(out.splitlines()[-1])
    assert 0.55 < d["cont_t"] - d["stop_t"] < 2.0, d


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP])
def test_a_signal_to_freeze_continues_the_target(standin, sig):
    p = subprocess.Popen([sys.executable, str(FAULTS / "freeze.py"), str(standin.pid), "--duration", "60"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_until(lambda: state(standin.pid) == "T", timeout=10)
        p.send_signal(sig)
        out, err = p.communicate(timeout=10)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 128 + sig, (p.returncode, err)
    assert state(standin.pid) != "T", "freeze.py left its target stopped"
    assert json.loads(out.splitlines()[-1])["interrupted"] == signal.Signals(sig).name
    assert "continued" in err, err


def test_kill_options_after_the_pid_are_its_own(standin, tmp_path):
    marker = tmp_path / "restarted"
    t0 = time.time()
    r = script("kill", standin.pid, "--restart-after", "0.8", "--", "sh", "-c", f"echo -- $0 > {marker}", "x")
    assert r.returncode == 0, r.stderr
    assert standin.wait(timeout=5) == -signal.SIGKILL
    d = json.loads(r.stdout.splitlines()[-1])
    assert d["restart_t"] - d["t"] >= 0.8, d  # --restart-after honoured, not taken for the command
    assert d["t"] >= t0
    assert wait_until(marker.exists, timeout=5)
    # A later `--` is the command's own.
    assert wait_until(lambda: marker.read_text() == "-- x\n", timeout=5), marker.read_text()


@pytest.mark.parametrize("args, said", [
    (["--", "no-such-program-evsil"], "no-such-program-evsil: no such program"),
    (["--restart-after", "0.1"], "--restart-after: give the command"),
    (["--"], "nothing after `--`"),
    (["--restart-after", "-1", "--", "true"], "--restart-after"),
    # time.sleep(1e300) raised OverflowError after the kill: the node was never started again.
    (["--restart-after", "1e300", "--", "true"], "--restart-after: 1e300: give a finite number of s >= 0 and at "
                                                  "most 86400"),
    (["--restart-log", "/nonexistent/dir/restart.log", "--", "true"],
     "--restart-log /nonexistent/dir/restart.log: cannot open it"),
    (["--restart-log", "x.log"], "--restart-log: give the command"),
])
def test_kill_refuses_a_bad_restart_before_killing(standin, args, said):
    r = script("kill", standin.pid, *args)
    assert r.returncode == 2 and said in r.stderr, r.stderr
    assert standin.poll() is None, "the target was killed although the restart could not happen"


@pytest.mark.parametrize("with_log", [False, True])
def test_a_restarted_command_holds_nothing_of_kill_pys(standin, tmp_path, with_log):
    """A caller that captures kill.py's output (subprocess.run, $(...), Bench.fault_script) gets it when
    kill.py exits, not when the restarted node does: the command had kill.py's stdout and stderr."""
    pidfile, log = tmp_path / "restarted.pid", tmp_path / "restart.log"
    cmd = ["sh", "-c", f"echo $$ > {pidfile}; echo out; echo err >&2; exec sleep 600"]
    restarted = None
    try:
        r = script("kill", standin.pid, "--restart-after", "0", *(["--restart-log", log] if with_log else []),
                   "--", *cmd, timeout=30)  # before: blocked until the restarted command exited (600 s)
        assert r.returncode == 0, r.stderr
        assert wait_until(lambda: pidfile.exists() and pidfile.read_text().strip(), timeout=10)
        restarted = int(pidfile.read_text())
        assert json.loads(r.stdout.splitlines()[-1])["restarted_pid"] == restarted
        assert "out" not in r.stdout.splitlines() and "err" not in r.stderr, (r.stdout, r.stderr)
        assert os.getsid(restarted) == restarted, "the restarted command is not in a session of its own"
        assert os.readlink(f"/proc/{restarted}/fd/0") == "/dev/null"
        if with_log:
            assert wait_until(lambda: log.read_text() == "out\nerr\n", timeout=10), log.read_text()
        else:
            assert os.readlink(f"/proc/{restarted}/fd/1") == os.readlink(f"/proc/{restarted}/fd/2") == "/dev/null"
    finally:
        if restarted is None and pidfile.exists() and pidfile.read_text().strip():
            restarted = int(pidfile.read_text())
        if restarted is not None:
            REAL_KILL(restarted, signal.SIGKILL)
