"""Did the machine itself run on time? Independent witnesses for a real-time measurement.

A real-time fault scenario says something about the control software only if
the machine ran the nodes on time. When a node's frames leave their 10 ms grid
(:class:`~evsil_harness.measure.PlatformStall`), two witnesses that have
nothing to do with the bench tell whether the *machine* stalled at the time:

* the hypervisor's **steal time** (``/proc/stat``): time a CPU of this VM
  wanted to run and the host ran another tenant;
* a **bare timer thread**, ``evsil tickprobe``: the nodes' own 10 ms clock
  (``clock_nanosleep`` on CLOCK_MONOTONIC), no bus, no model. If it woke more
  than ``LATE_MS`` late or skipped a tick, nothing on this machine could have
  ticked on time.

A stall the witnesses saw is the platform's: the scenario is repeated, and if
every attempt stalls that way the requirement is NOT VERIFIED
(:func:`~evsil_harness.measure.not_verified`). A stall they did not see is the
bench's own and fails the test. :func:`wait_until_quiet` waits for a calmer
moment before a repeat.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import time

#: A probe wake-up later than this (ms) is a machine stall: the harness's grid tolerance.
LATE_MS = 4.0
#: Steal above this share of an attempt's wall time on any CPU is a machine stall.
STEAL_SHARE = 0.01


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


def steal_since(before: dict[str, float]) -> float:
    """The largest per-CPU steal (ms) since ``before`` (a :func:`steal_ms` reading)."""
    now = steal_ms()
    return max((now[c] - before.get(c, now[c]) for c in now), default=0.0)


@dataclasses.dataclass
class Verdict:
    """What the witnesses saw over one attempt."""

    seconds: float
    steal_ms: float
    #: The probe's latest wake-up (ms) and its skipped ticks; None: no probe ran.
    probe_max_late_ms: float | None = None
    probe_misses: int | None = None

    @property
    def stalled(self) -> bool:
        """The machine itself missed real time during the attempt."""
        if self.steal_ms > STEAL_SHARE * self.seconds * 1e3:
            return True
        return bool((self.probe_max_late_ms or 0.0) > LATE_MS or (self.probe_misses or 0) > 0)

    def __str__(self) -> str:
        probe = ("no probe" if self.probe_max_late_ms is None else
                 f"evsil tickprobe beside it: latest wake-up {self.probe_max_late_ms:.1f} ms, "
                 f"{self.probe_misses} ticks skipped")
        return f"over {self.seconds:.1f} s: hypervisor steal {self.steal_ms:.0f} ms on a CPU, {probe}"


class Witness:
    """``with Witness(evsil) as w: ...`` then ``w.verdict``: the witnesses over the block.

    ``evsil``: the ``evsil`` binary for the probe (None: steal time only).
    """

    def __init__(self, evsil: os.PathLike | str | None):
        self.evsil = evsil
        self.verdict: Verdict | None = None
        self._proc: subprocess.Popen | None = None

    def __enter__(self) -> "Witness":
        self._t0 = time.monotonic()
        self._steal0 = steal_ms()
        if self.evsil is not None:
            try:
                self._proc = subprocess.Popen([str(self.evsil), "tickprobe", "--seconds", "900", "--json"],
                                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            except OSError:
                self._proc = None
        return self

    def __exit__(self, *exc) -> None:
        late = misses = None
        if self._proc is not None:
            late, misses = _stop_probe(self._proc)
        self.verdict = Verdict(time.monotonic() - self._t0, steal_since(self._steal0), late, misses)


def _stop_probe(p: subprocess.Popen) -> tuple[float | None, int | None]:
    """SIGTERM ends the probe early; it prints its JSON result then. (None, None) if it printed none."""
    try:
        p.send_signal(signal.SIGTERM)
        out, _ = p.communicate(timeout=10)
        d = json.loads(out.strip().splitlines()[-1])
        worst = d.get("worst") or []
        late = max((w["late_us"] for w in worst), default=0.0) / 1e3
        return late, int(d.get("deadline_misses", 0))
    except (subprocess.TimeoutExpired, OSError, ValueError, IndexError, KeyError, TypeError):
        p.kill()
        p.wait()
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
