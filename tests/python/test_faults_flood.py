"""Flood: 2 s of 4000 frames/s on the bus (more than a 500 kbit/s CAN bus carries), half unknown IDs,
half junk with the IDs of every E2E-protected message and a certainly wrong CRC. Both nodes on one bus.

Requirement: control continues, at most one deadline miss per process per second of flood, no frame of
the legitimate nodes lost from the log.
"""

from __future__ import annotations

import bisect
import math
import time

import pytest

from evsil_harness import CRUISE_AFTER_S, e2e
from evsil_harness.fixtures import run_scenario
from evsil_harness.measure import Figure, PlatformStall, grid_of, record, require, tick_frames
from evsil_harness.reactions import unexpected_safe_states

FLOOD_S = 2.0
RATE = 4000


def drive(b):
    b.wait_cruise()
    b.sleep_until(CRUISE_AFTER_S + 0.3)
    summary = b.fault_script("flood", "--bus", b.urls["vcu"], "--duration", FLOOD_S, "--rate", RATE)
    time.sleep(0.5)
    return summary


def missed_slots(log, node, grid, a, b, flood_times):
    """Ticks of ``node`` that did not happen in their slot within [a, b] (a deadline miss skips them), split
    into those while the flood ran and those while the flood sender itself was stopped too (a gap of more
    than 10 ms in the flood's own frames around the slot): the machine stalled, not a flood effect."""
    ks = {grid.slot(r.t) for r in tick_frames(log, node, a, b)}
    lo, hi = grid.slot(a) + 1, grid.slot(b) - 1
    flooding, stalled = [], []
    for k in range(lo, hi + 1):
        if k in ks:
            continue
        start = grid.t0 + grid.phase + k * 0.010
        i = bisect.bisect_left(flood_times, start)
        before = flood_times[i - 1] if i > 0 else a
        after = flood_times[i] if i < len(flood_times) else b
        (stalled if after - before > 0.010 else flooding).append(k)
    return flooding, stalled


def analyze(b, summary):
    log = b.log("vcu")
    a, z = summary["first_t"], summary["last_t"]
    out = {"summary": summary, "health": b.check_health(), "plant": b.report("plant"), "vcu": b.report("vcu")}
    # From 1.5 s before: a reaction to a stall just before the flood would still show (DEGRADED ramp).
    out["unexpected"] = unexpected_safe_states(b, a - 1.5, z + 0.1)
    flood_times = [r.t for r in log.records if 0x200 <= r.id < 0x240]
    out["missed"] = {n: missed_slots(log, n, grid_of(log, n, b.t0), a, z, flood_times) for n in ("plant", "vcu")}
    # Ticks missed on one CPU while the flooder ran on the other: the hypervisor's steal time tells
    # whether that CPU was taken from the VM (a platform stall) during the flood.
    steal = max(summary.get("steal_ms", {}).values(), default=0.0)
    over = [n for n, (flooding, _) in out["missed"].items() if len(flooding) > math.ceil(FLOOD_S)]
    if over and steal >= 10.0:
        raise PlatformStall(f"{', '.join(over)} missed {[len(out['missed'][n][0]) for n in over]} ticks during "
                            f"the flood while the hypervisor stole {steal:.0f} ms of a CPU from the VM",
                            window=(a, z))
    out["steal"] = steal
    speeds = [r["VehicleSpeed"] for r in log.of("ESC_State", after=a, before=z) if r.e2e_ok]
    out["speed"] = (min(speeds), max(speeds)) if speeds else None
    states = {str(s["VcuState"]) for s in log.of("VCU_Status", after=a, before=z) if s.e2e_ok}
    out["states"] = states
    gaps = []
    for m in b.db.messages:
        if not e2e.is_protected(m):
            continue
        rs = [r for r in log.of(m.name, after=a - 0.05, before=z + 0.05) if r.e2e_ok]
        for p, q in zip(rs, rs[1:]):
            if e2e.next_counter(p.counter) != q.counter:
                gaps.append(f"{m.name}: counter {p.counter} then {q.counter} at {q.t:.6f}")
    out["gaps"] = gaps
    out["junk_on_bus"] = log.count("VCU_MotorCmd", lambda r: r.e2e_ok is False, after=a - 0.05, before=z + 0.05)
    return out


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return run_scenario(tmp_path_factory, "flood", drive, analyze, topology="direct")


def test_control_continues_during_the_flood(run):
    s = run["summary"]
    record("flood", Figure("flood rate", s["rate"], unit="frames/s", detail=f"{s['sent']} frames"))
    assert s["rate"] >= 0.9 * RATE, s
    assert not run["unexpected"], "\n".join(run["unexpected"])
    assert run["states"] == {"DRIVE"}, f"VcuState during the flood: {run['states']}"
    lo, hi = run["speed"]
    require("flood", Figure("speed deviation from 30 km/h during the flood", max(30 - lo, hi - 30), unit="km/h",
                            limit=1.0))
    # The junk reached the nodes and was rejected there, not lost before.
    assert run["plant"]["counters"]["e2e_crc_error"] >= 0.9 * s["by_id"].get("0A0", 0) + \
        0.9 * s["by_id"].get("0A1", 0) + 0.9 * s["by_id"].get("0A2", 0), run["plant"]["counters"]


def test_at_most_one_deadline_miss_per_second_of_flood(run):
    limit = math.ceil(FLOOD_S)
    for node in ("plant", "vcu"):
        flooding, stalled = run["missed"][node]
        require("flood", Figure(f"{node} deadline misses during the flood", len(flooding), unit="ticks",
                                limit=limit, detail=f"{FLOOD_S:g} s of flood; {len(stalled)} more while the "
                                                    f"flood sender was stopped too (machine stall); steal "
                                                    f"{run['steal']:.0f} ms; whole run: "
                                                    f"{run[node]['deadline_misses']}"))


def test_no_legitimate_frame_lost_from_the_log(run):
    assert not run["gaps"], "\n".join(run["gaps"][:5])
    assert run["junk_on_bus"] > 0
    for node, c in run["health"].items():
        require("flood", Figure(f"{node} frames in the log vs its report", c["log"] - c["reports"], unit="frames",
                                limit=0, op="=="))
