"""Did the machine itself run on time? Independent witnesses for a real-time measurement.

A real-time fault scenario says something about the control software only if
the machine ran the nodes on time. When a node's frames leave their 10 ms grid
(:class:`~evsil_harness.measure.PlatformStall`, with the stall's time window),
two witnesses that have nothing to do with the bench tell whether the
*machine* stalled at that time:

* the hypervisor's **steal time** (``/proc/stat``, sampled every 100 ms): time
  a CPU of this VM wanted to run and the host ran another tenant;
* a **bare timer thread**, ``evsil tickprobe``, on the nodes' clock
  (``clock_nanosleep`` on CLOCK_MONOTONIC) with a 1 ms period, no bus, no model,
  SCHED_FIFO above every bench thread when the bench runs SCHED_FIFO (so a busy
  bench thread cannot delay it; only the machine can). If it woke more than
  ``LATE_MS`` late in the window, nothing on this machine ticked on time then.

A stall they saw is the machine's: the scenario is repeated, and if every
attempt stalls that way the requirement is NOT VERIFIED
(:func:`~evsil_harness.measure.not_verified`). A stall they did not see is the
bench's own and fails the test. Neither witness is perfect (the probe keeps
only its five worst wake-ups; a full list of stalls elsewhere counts as seen;
steal is counted in 10 ms clock ticks), so the verdict leans to "the machine"
only on positive evidence near the stall. :func:`wait_until_quiet` waits for a
calmer moment before a repeat.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import threading
import time

#: A probe wake-up later than this (ms) is a machine stall: the harness's grid tolerance.
LATE_MS = 4.0
#: Steal above this share of an attempt's wall time on any CPU is a machine stall (no window known).
STEAL_SHARE = 0.01
#: Steal in a stall's window (ms, on any CPU) that makes it the machine's: one clock tick of /proc/stat.
STEAL_IN_WINDOW_MS = 10.0
#: A stall's window is widened by this (s) on both sides: its evidence may start a little before.
MARGIN_S = 0.05
#: The probe's period (us): 1 ms, so that a stall of a few milliseconds cannot fall between wake-ups.
PROBE_PERIOD_US = 1000
#: The probe's SCHED_FIFO priority where real time is permitted: above every thread of the bench
#: (tick threads 50), so that only the machine, never a busy bench thread, can make it late.
PROBE_RT_PRIORITY = 60
#: The probe reports its worst wake-ups; this many (cli/src/cmd/tickprobe.rs, WorstWakeups<5>).
PROBE_WORST = 5
#: Without a window, this many probe wake-ups over LATE_MS make the attempt the machine's.
REPEATED = 3
#: Steal is sampled this often (s) while an attempt runs.
STEAL_SAMPLE_S = 0.1


def steal_ms() -> dict[str, float]:
    """Per-CPU steal time so far (ms): time the hypervisor ran something else while this VM's CPU wanted
    to run. {} where /proc/stat has no steal column."""
    out = {}
    try:
        hz = os.sysconf("SC_CLK_TCK")
        with open("/proc/stat") as f:
            for ln in f:
                parts = ln.split()
                if parts and parts[0].startswith("cpu") and parts[0] != "cpu" and len(parts) > 8:
                    out[parts[0]] = int(parts[8]) * 1000.0 / hz
    except (OSError, ValueError):
        return {}
    return out


def steal_since(before: dict[str, float], now: dict[str, float] | None = None) -> float:
    """The largest per-CPU steal (ms) between ``before`` and ``now`` (:func:`steal_ms` readings; now: read it)."""
    now = steal_ms() if now is None else now
    return max((now[c] - before.get(c, now[c]) for c in now), default=0.0)


@dataclasses.dataclass
class Verdict:
    """What the witnesses saw over one attempt (times in wall-clock seconds, as the logs' stamps)."""

    seconds: float
    steal_ms: float
    #: The probe's worst wake-ups: (deadline, late ms); None: no probe result.
    probe_late: list[tuple[float, float]] | None = None
    #: The probe's skipped 1 ms ticks (reported, not judged: any hiccup over 1 ms is one).
    probe_misses: int | None = None
    #: Steal samples: (start, end, ms on the CPU that lost most) every STEAL_SAMPLE_S.
    steal_samples: list[tuple[float, float, float]] = dataclasses.field(default_factory=list)

    @property
    def probe_max_late_ms(self) -> float | None:
        return None if self.probe_late is None else max((late for _, late in self.probe_late), default=0.0)

    def saw(self, window: tuple[float, float] | None = None) -> bool:
        """The machine itself missed real time in ``window`` (a stall's [from, to]), or in the attempt.

        In a window: a probe wake-up more than LATE_MS late overlapping it (or so many late ones
        that the probe's list of its worst is full of them and cannot say), or STEAL_IN_WINDOW_MS
        of steal in it. Without one: steal above STEAL_SHARE of the attempt, or REPEATED late
        wake-ups of the probe.
        """
        if window is None:
            # Anywhere in the attempt: repeated stalls, not one blip (a stall without a window, such as
            # a reaction that never came, is the bench's unless the machine kept stalling).
            if self.steal_ms > STEAL_SHARE * self.seconds * 1e3:
                return True
            return sum(1 for _, ms in self.probe_late or [] if ms > LATE_MS) >= REPEATED
        a, b = window[0] - MARGIN_S, window[1] + MARGIN_S
        if self.probe_late is not None:
            late = [(t, ms) for t, ms in self.probe_late if ms > LATE_MS]
            if any(t < b and t + ms / 1e3 > a for t, ms in late):
                return True
            if len(late) >= PROBE_WORST:
                return True
        return sum(ms for t0, t1, ms in self.steal_samples if t0 < b and t1 > a) >= STEAL_IN_WINDOW_MS

    def __str__(self) -> str:
        probe = ("no probe" if self.probe_late is None else
                 f"evsil tickprobe beside it: worst wake-up {self.probe_max_late_ms:.1f} ms late, "
                 f"{self.probe_misses} of its 1 ms ticks skipped")
        return f"over {self.seconds:.1f} s: hypervisor steal {self.steal_ms:.0f} ms on a CPU, {probe}"


class Witness:
    """``with Witness(evsil) as w: ...`` then ``w.verdict``: the witnesses over the block.

    ``evsil``: the ``evsil`` binary for the probe (None: steal time only); ``rt_priority``: run the
    probe SCHED_FIFO at this priority (give it whenever the bench's threads run SCHED_FIFO).
    """

    def __init__(self, evsil: os.PathLike | str | None, rt_priority: int | None = None):
        self.evsil, self.rt_priority = evsil, rt_priority
        self.verdict: Verdict | None = None
        self._proc: subprocess.Popen | None = None
        self._samples: list[tuple[float, float, float]] = []
        self._stop = threading.Event()
        self._sampler: threading.Thread | None = None

    def __enter__(self) -> "Witness":
        self._t0 = time.monotonic()
        self._wall_minus_mono = time.time() - time.monotonic()
        self._steal0 = steal_ms()
        if self.evsil is not None:
            cmd = [str(self.evsil), "tickprobe", "--seconds", "900", "--period-us", str(PROBE_PERIOD_US), "--json"]
            if self.rt_priority is not None:
                cmd += ["--rt", "--rt-priority", str(self.rt_priority)]
            try:
                self._proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            except OSError:
                self._proc = None
        if self._steal0:
            self._sampler = threading.Thread(target=self._sample, name="steal-witness", daemon=True)
            self._sampler.start()
        return self

    def _sample(self) -> None:
        prev, t_prev = self._steal0, time.time()
        while not self._stop.wait(STEAL_SAMPLE_S):
            now, t = steal_ms(), time.time()
            self._samples.append((t_prev, t, steal_since(prev, now)))
            prev, t_prev = now, t

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._sampler is not None:
            self._sampler.join(2)
        late = misses = None
        if self._proc is not None:
            late, misses = _stop_probe(self._proc, self._wall_minus_mono)
        self.verdict = Verdict(time.monotonic() - self._t0, steal_since(self._steal0), late, misses,
                               list(self._samples))


def _stop_probe(p: subprocess.Popen, wall_minus_mono: float) -> tuple[list[tuple[float, float]] | None, int | None]:
    """SIGTERM ends the probe early; it prints its JSON result then: its worst wake-ups as (wall-clock
    deadline, ms late) and its skipped ticks. (None, None) if it printed none."""
    try:
        p.send_signal(signal.SIGTERM)
        out, _ = p.communicate(timeout=10)
        d = json.loads(out.strip().splitlines()[-1])
        if not isinstance(d, dict):
            return None, None
        worst = [(float(w["deadline_ns"]) / 1e9 + wall_minus_mono, float(w["late_us"]) / 1e3)
                 for w in d.get("worst") or []]
        return worst, int(d.get("deadline_misses", 0))
    except (subprocess.TimeoutExpired, OSError, ValueError, IndexError, KeyError, TypeError, AttributeError):
        p.kill()
        p.communicate()
        return None, None


def wait_until_quiet(max_s: float = 10.0, window_s: float = 1.0) -> float:
    """Waits (at most ``max_s``) until a ``window_s`` passes with steal under :data:`STEAL_SHARE`.

    Returns the seconds waited. Where there is no steal counter it returns at once.
    """
    t0 = time.monotonic()
    if not steal_ms():
        return 0.0
    while time.monotonic() - t0 < max_s:
        before = steal_ms()
        time.sleep(window_s)
        if steal_since(before) <= STEAL_SHARE * window_s * 1e3:
            break
    return time.monotonic() - t0


#: A stalling machine's busy loop, one per CPU: SCHED_FIFO at argv[2] pinned to CPU argv[1], a burst
#: of argv[3] ms every argv[4] s for argv[5] s. It prints "ready" (or "refused ..." and exits 3 when
#: SCHED_FIFO is refused), reads the common start (CLOCK_MONOTONIC s) from stdin, so that the bursts
#: of all CPUs overlap (a thread the kernel can move would escape to a CPU that is not busy), then
#: prints the wall-clock start of every burst. It dies with its parent.
_STALL_CHILD = """
import ctypes, os, signal, sys, time
try:
    ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG: never outlive the harness
except (OSError, AttributeError):
    pass
cpu, prio, burst_ms, every_s, seconds = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4]), float(sys.argv[5])
try:
    os.sched_setaffinity(0, {cpu})
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
except (OSError, AttributeError) as e:
    print("refused", e, flush=True)
    sys.exit(3)
print("ready", flush=True)
t0 = float(sys.stdin.readline())
k = 1
while True:
    start = t0 + k * every_s
    if start + burst_ms / 1e3 > t0 + seconds:
        break
    time.sleep(max(0.0, start - time.monotonic()))
    print(time.time(), flush=True)
    while time.monotonic() < start + burst_ms / 1e3:
        pass
    k += 1
"""


class StallingMachine:
    """``with StallingMachine(...) as s: ...``: the machine stalls, as a noisy host does.

    One SCHED_FIFO busy loop per CPU (priority 90, above the probe and every bench thread) takes the
    whole machine for ``burst_ms`` every ``every_s`` seconds: nothing else runs then, as when the
    hypervisor runs another tenant. To check the witnesses (and the NOT VERIFIED path) on a real stall,
    not a described one; ``s.bursts`` are the bursts' wall-clock starts. Needs SCHED_FIFO
    (:attr:`refused` says why not). By hand: ``python -m evsil_harness.machine --seconds 60`` (in the
    repository: ``PYTHONPATH=harness``) beside a test run.
    """

    def __init__(self, seconds: float = 60.0, burst_ms: float = 30.0, every_s: float = 0.4, priority: int = 90):
        self.args = (priority, burst_ms, every_s, seconds)
        self.refused: str | None = None
        self.bursts: list[float] = []
        self._procs: list[subprocess.Popen] = []
        self._readers: list[threading.Thread] = []

    def __enter__(self) -> "StallingMachine":
        cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else [0]
        try:
            for cpu in cpus:
                p = subprocess.Popen([sys.executable, "-c", _STALL_CHILD, str(cpu), *map(str, self.args)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                     text=True)
                self._procs.append(p)
                first = (p.stdout.readline() if p.stdout else "").strip()
                if first != "ready":
                    self.refused = first or f"the busy loop on CPU {cpu} exited ({p.poll()})"
                    break
            if not self.refused:
                # One start for all: the first bursts begin `every_s` after it, on every CPU at once.
                t0 = f"{time.monotonic():.6f}\n"
                for p in self._procs:
                    if p.stdin:
                        p.stdin.write(t0)
                        p.stdin.close()
                for p in self._procs:
                    t = threading.Thread(target=self._read, args=(p,), daemon=True)
                    t.start()
                    self._readers.append(t)
        except BaseException:
            self.__exit__()
            raise
        if self.refused:
            self.__exit__()
        return self

    def _read(self, p: subprocess.Popen) -> None:
        for line in p.stdout or []:
            try:
                self.bursts.append(float(line))
            except ValueError:
                pass

    def __exit__(self, *exc) -> None:
        for p in self._procs:
            if p.poll() is None:
                p.kill()
            p.wait()
        for t in self._readers:
            t.join(2)
        self._procs = []


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description="Stall this machine as a noisy host does (SCHED_FIFO bursts on every "
                                             "CPU), to watch the harness tell the machine's stalls from the bench's.")
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--burst-ms", type=float, default=30.0)
    ap.add_argument("--every", type=float, default=0.4, help="seconds between bursts")
    a = ap.parse_args()
    if not 0 < a.burst_ms / 1e3 < a.every:
        ap.error("--burst-ms must be shorter than --every (the machine must run between bursts)")
    with StallingMachine(a.seconds, a.burst_ms, a.every) as s:
        if s.refused:
            raise SystemExit(f"cannot stall the machine: SCHED_FIFO refused ({s.refused}); run as root")
        print(f"stalling every CPU for {a.burst_ms:g} ms every {a.every:g} s for {a.seconds:g} s", flush=True)
        try:
            time.sleep(a.seconds)
        except KeyboardInterrupt:
            pass
