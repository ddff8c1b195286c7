"""`evsil replay bus` onto the UDP bus, recorded again by python-can (inside
scripts/netns-run): the frames come back complete and in order, at their
recorded relative times (timing error bounded generously: this is a shared
2-core machine), and Ctrl-C stops the playback cleanly.
"""

from __future__ import annotations

import re
import signal
import subprocess
import threading
import time

import can
import pytest

from conftest import ROOT, candump_frame

#: Generous bound on the 99th percentile of the timing error (shared 2-core CI machines).
P99_BOUND_MS = 5.0


@pytest.fixture(scope="module")
def two_seconds_of_a_run(evsil_bin, tmp_path_factory):
    """The first 2 s (200 ticks, about 2000 frames) of an in-process accel-50 run's log."""
    out = tmp_path_factory.mktemp("replay-bus") / "run"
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


def play(evsil_bin, log, *args):
    return subprocess.Popen(
        [str(evsil_bin), "replay", "bus", str(log), "--bus", "udp", *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


def receive(bus: can.BusABC, n: int, timeout: float) -> list[can.Message]:
    got = []
    end = time.monotonic() + timeout
    while len(got) < n and time.monotonic() < end:
        m = bus.recv(timeout=0.2)
        if m is not None:
            got.append(m)
    return got


def percentile(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def playback_attempt(evsil_bin, bus, log) -> tuple[float, float, str]:
    """Plays `log` once; checks order and completeness; returns (evsil's p99 us, receive p99 ms, summary)."""
    lines = log.read_text().splitlines()
    want = [l.split()[2] for l in lines]
    log_t = [float(l.split()[0].strip("()")) for l in lines]
    p = play(evsil_bin, log, "--rt")
    got = receive(bus, len(want), timeout=15)
    out, err = p.communicate(timeout=15)
    assert p.returncode == 0, out + err
    assert [candump_frame(m) for m in got] == want, "frames lost, added or reordered"
    assert f"{len(want)} frames sent, 0 failed" in out
    # Receive time (python-can's, kernel timestamps) against the log's relative time.
    errors_ms = [abs((m.timestamp - got[0].timestamp) - (t - log_t[0])) * 1e3 for m, t in zip(got, log_t)]
    p50, p99, worst = percentile(errors_ms, 0.5), percentile(errors_ms, 0.99), max(errors_ms)
    m = re.search(r"p50 (\d+) us, p99 (\d+) us, max (\d+) us", out)
    assert m, out
    summary = (
        f"{out.strip()}\n  python-can receive time vs log ({len(got)} frames): p50 {p50:.3f} ms, "
        f"p99 {p99:.3f} ms, max {worst:.3f} ms, last frame {errors_ms[-1]:.3f} ms"
    )
    return int(m.group(2)), p99, summary


def test_playback_reproduces_the_frames_in_order_and_time(evsil_bin, pycan_bus, two_seconds_of_a_run):
    # Best of three: a neighbour's build can stall this shared machine for
    # 100 ms even under SCHED_FIFO; a sender that drifts fails every attempt.
    best = None
    for attempt in range(3):
        sent_p99_us, rx_p99_ms, summary = playback_attempt(evsil_bin, pycan_bus, two_seconds_of_a_run)
        print(f"\nattempt {attempt + 1}:\n{summary}")
        best = min(best or (sent_p99_us, rx_p99_ms), (sent_p99_us, rx_p99_ms))
        if sent_p99_us < P99_BOUND_MS * 1000 and rx_p99_ms < P99_BOUND_MS:
            break
    assert best[0] < P99_BOUND_MS * 1000, f"evsil's timing error p99 {best[0]} us in the best attempt"
    assert best[1] < P99_BOUND_MS, f"receive-time error p99 {best[1]:.3f} ms in the best attempt"


def test_only_one_message_at_double_speed(evsil_bin, pycan_bus, two_seconds_of_a_run):
    lines = two_seconds_of_a_run.read_text().splitlines()
    want = [l.split()[2] for l in lines if " 140#" in l]
    p = play(evsil_bin, two_seconds_of_a_run, "--only", "ESC_State", "--speed", "2")
    started = time.monotonic()
    got = receive(pycan_bus, len(want), timeout=10)
    out, err = p.communicate(timeout=10)
    assert p.returncode == 0, out + err
    assert [candump_frame(m) for m in got] == want
    span = got[-1].timestamp - got[0].timestamp
    print(f"\n{out.strip()}\n{len(got)} ESC_State frames over {span:.3f} s")
    assert 0.9 < span < 1.1, f"2 s of log at double speed took {span:.3f} s"
    assert time.monotonic() - started < 5


def test_ctrl_c_stops_cleanly(evsil_bin, pycan_bus, two_seconds_of_a_run):
    got: list[can.Message] = []
    stop = threading.Event()

    def listen():
        while not stop.is_set():
            m = pycan_bus.recv(timeout=0.1)
            if m is not None:
                got.append(m)

    listener = threading.Thread(target=listen)
    listener.start()
    try:
        p = play(evsil_bin, two_seconds_of_a_run, "--loop", "0")
        time.sleep(0.7)
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=5)
        time.sleep(0.5)  # anything still in flight arrives; nothing new is sent
    finally:
        stop.set()
        listener.join()
    assert p.returncode == 0, out + err
    assert "stopped by SIGINT" in out, out
    sent = int(re.search(r"evsil replay bus: (\d+) frames sent", out).group(1))
    print(f"\n{out.strip()}\npython-can received {len(got)} of {sent}")
    assert sent > 100 and len(got) == sent
