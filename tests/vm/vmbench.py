"""The harness's bench for the VM: the gateway topology on vcan0/vcan1 with the kernel's CAN gateway (can-gw).

    evsil-ecu  <->  vcan0  <-- can-gw rules, one per ID -->  vcan1  <->  evsil-plant

Why not the harness's Python gateway (scripts/faults/gateway.py) in the VM: under qemu
software emulation it forwards about 250 frames/s and the bench puts about 1000 frames/s
through it (measured: of ~4000 plant frames in a run it received 278, the rest overflowed
its socket), so the VCU never leaves INIT. can-gw forwards inside the kernel, in the
sender's own send call, with nothing to fall behind.

Routing is the Python gateway's: by ID, as a CAN gateway does. A frame goes to the other
bus when a node there reads it: the plant's messages (MCU, BMS, ESC, the SIL_ tick and
plant bookkeeping) to vcan0, the VCU's and the tester's to vcan1; a VCU_MotorCmd spoofed
on vcan1 is never forwarded to the VCU. A ``drop`` fault deletes the rules of its IDs for
its duration and puts them back (what the kernel did is then read from the two recorders'
logs: :func:`dropped_frames`).
"""

from __future__ import annotations

import collections
import dataclasses
import json
import subprocess
import threading
import time

import vmlib
from evsil_harness.bench import Bench
from evsil_harness.canlog import Log
from evsil_harness.udpbus import open_bus

SIDES = ("vcu", "plant")
IFACE = {"vcu": vmlib.VCU_IFACE, "plant": vmlib.PLANT_IFACE}
#: Data and remote frames of exactly one standard ID (the EFF flag must be clear).
STD_MASK = 0x800007FF


@dataclasses.dataclass
class Rule:
    id: int
    kind: str
    source: str
    ids: list
    t_call: float  # wall clock when the rules started to be deleted
    t_start: float  # ... when all were deleted (the fault is on)
    t_restore: float = 0.0  # ... when they started to be added back
    t_end: float = 0.0  # ... when all were back


class KernelGateway:
    """can-gw forwarding rules for the two buses, with ``drop`` faults. Client API as the harness's
    :class:`~evsil_harness.gateway.GatewayClient` where the tests use it (drop, clear, rule, ping)."""

    def __init__(self, db, events=None):
        self.db = db
        #: Every cangw call, as JSON lines (wall-clock start and end, arguments, status).
        self.events = events
        self.routes: dict[str, list[int]] = {"plant": [], "vcu": []}
        for m in db.messages:
            side = "vcu" if set(m.senders) & {"VCU", "TESTER"} else "plant"
            if not m.is_extended_frame:
                self.routes[side].append(m.frame_id)
        self.rules: list[Rule] = []
        self._timers: list[threading.Timer] = []
        self._removed: set[tuple[str, int]] = set()
        self._lock = threading.Lock()

    def _cangw(self, op: str, source: str, can_id: int) -> None:
        dest = "plant" if source == "vcu" else "vcu"
        argv = ["cangw", op, "-s", IFACE[source], "-d", IFACE[dest], "-e", "-f", f"{can_id:03X}:{STD_MASK:08X}"]
        t = time.time()
        r = subprocess.run(argv, capture_output=True, text=True, timeout=30)
        if self.events is not None:
            with open(self.events, "a") as f:
                f.write(json.dumps({"t": t, "done": time.time(), "argv": argv[1:], "status": r.returncode,
                                    "stderr": r.stderr.strip()}) + "\n")
        if r.returncode != 0:
            raise RuntimeError(f"{' '.join(argv)} failed: {r.stderr.strip()} (is can-gw loaded?)")

    def start(self) -> None:
        subprocess.run(["cangw", "-F"], capture_output=True, timeout=30)
        for side in SIDES:
            for can_id in self.routes[side]:
                self._cangw("-A", side, can_id)

    def _ids(self, ids) -> list[int]:
        out = []
        for i in ids:
            out.append(i if isinstance(i, int) else self.db.get_message_by_name(i).frame_id)
        return out

    def drop(self, source: str = "plant", ids=None, duration: float = 0.3, **kw) -> int:
        """Frames of ``ids`` from ``source`` are not forwarded for ``duration`` s; returns the rule id."""
        if source not in SIDES or ids is None or kw:
            raise ValueError("the kernel gateway drops given IDs from one side (vcu or plant) only")
        can_ids = self._ids(ids)
        t_call = time.time()
        with self._lock:
            for can_id in can_ids:
                self._cangw("-D", source, can_id)
                self._removed.add((source, can_id))
        rule = Rule(len(self.rules) + 1, "drop", source, can_ids, t_call, time.time())
        self.rules.append(rule)
        timer = threading.Timer(duration, self._restore, args=(rule,))
        timer.daemon = True
        self._timers.append(timer)
        timer.start()
        return rule.id

    def _restore(self, rule: Rule) -> None:
        rule.t_restore = rule.t_restore or time.time()
        with self._lock:
            for can_id in rule.ids:
                if (rule.source, can_id) in self._removed:
                    self._cangw("-A", rule.source, can_id)
                    self._removed.discard((rule.source, can_id))
            rule.t_end = rule.t_end or time.time()

    def rule(self, rule_id: int) -> Rule:
        return self.rules[rule_id - 1]

    def clear(self) -> None:
        """Ends every fault now (the forwarding rules are all back)."""
        for t in self._timers:
            t.cancel()
        for r in self.rules:
            self._restore(r)

    def ping(self) -> dict:
        return {"ok": True, "buses": dict(IFACE)}

    def close(self) -> None:
        self.clear()
        if self.events is not None:
            # The kernel's own count of what each rule handled.
            listing = subprocess.run(["cangw", "-L"], capture_output=True, text=True, timeout=30).stdout
            with open(self.events, "a") as f:
                f.write(json.dumps({"t": time.time(), "rules": listing.splitlines()}) + "\n")
        subprocess.run(["cangw", "-F"], capture_output=True, timeout=30)


#: What the tests wait for on the watchers (wait_cruise: VCU_Status DRIVE, ESC_State speed).
WATCHED = ("VCU_Status", "ESC_State")


class VmBench(Bench):
    """:class:`~evsil_harness.bench.Bench` on vcan0/vcan1 for the VM, with two differences:

    * the gateway topology forwards by can-gw (:class:`KernelGateway`), not by the Python gateway;
    * the test's watchers get only the messages the tests wait for (:data:`WATCHED`), by kernel
      filter (python-can ``can_filters``): a watcher reading every frame in Python falls behind
      under emulation (measured: 20 of ~300 VCU_Status frames in 3 s), loses frames to its
      socket buffer, and takes CPU from the nodes.

    Everything else is the harness's: recorders first (every frame, kernel time stamps), both
    nodes on one start instant, the same stop order and health checks.
    """

    def __init__(self, workdir, topology: str = "gateway", **kw):
        super().__init__(workdir, topology=topology, transport="socketcan", **kw)
        self.kgw: KernelGateway | None = None

    #: Recorders start slowly under emulation.
    RECORDER_READY_S = 20.0

    def _start_gateway(self) -> None:
        self.kgw = KernelGateway(self.db, self.workdir / "cangw-events.jsonl")
        self.kgw.start()
        self.gateway = self.kgw

    def _open_watch_bus(self, side: str):
        filters = [{"can_id": self.db.get_message_by_name(n).frame_id, "can_mask": 0x7FF, "extended": False}
                   for n in WATCHED]
        return open_bus(self.urls[side], can_filters=filters)

    def stop(self) -> None:
        try:
            super().stop()
        finally:
            if self.kgw is not None:
                self.kgw.close()


def dropped_frames(b: Bench, name: str, rule: Rule) -> tuple[list, list]:
    """The ``name`` frames of the plant's bus that never reached the VCU's bus: (those sent while
    ``rule`` was on, the others). Frames are matched by their bytes (E2E counter and CRC included);
    a forwarded frame can reach the other bus tens of milliseconds later under emulation (can-gw
    forwards in softirq context, which the real-time nodes can delay), so the VCU's side is
    searched with a margin."""
    src = b.log("plant").of(name)
    left = collections.Counter(r.data for r in b.log("vcu").of(name))
    during, other = [], []
    for r in src:
        if left[r.data] > 0:
            left[r.data] -= 1
        elif rule.t_call <= r.t <= rule.t_end:
            during.append(r)
        else:
            other.append(r)
    extra = sum(left.values())
    if extra:
        raise AssertionError(f"{name}: {extra} frames on the VCU's bus that the plant's bus never had")
    return during, other


def forwarding_delays_ms(b: Bench) -> list[float]:
    """Kernel time on vcan0 minus kernel time on vcan1 of each forwarded plant frame (ms): how long
    can-gw's softirq took to get to it."""
    plant_ids = {m.frame_id for m in b.db.messages if set(m.senders) & {"MCU", "BMS", "ESC"}}
    vcu = {}
    for r in b.log("vcu").records:
        vcu.setdefault((r.id, r.data), []).append(r.t)
    out = []
    for r in b.log("plant").records:
        if r.id not in plant_ids:
            continue
        ts = vcu.get((r.id, r.data))
        if ts:
            t = min(ts, key=lambda x: abs(x - r.t))
            if abs(t - r.t) < 0.5:
                out.append((t - r.t) * 1e3)
    return out


def forwarded_counts(b: Bench) -> dict[str, tuple[int, int]]:
    """Per message: (frames on its sender's bus, frames on the other bus)."""
    out = {}
    logs: dict[str, Log] = {s: b.log(s) for s in SIDES}
    for m in b.db.messages:
        if m.is_extended_frame:
            continue
        side = "vcu" if set(m.senders) & {"VCU", "TESTER"} else "plant"
        other = "plant" if side == "vcu" else "vcu"
        out[m.name] = (len(logs[side].of(m.name)), len(logs[other].of(m.name)))
    return out


__all__ = ["KernelGateway", "VmBench", "dropped_frames", "forwarded_counts", "forwarding_delays_ms"]
