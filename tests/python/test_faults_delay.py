"""Delay: the gateway holds frames (order kept).

Requirement: a delay beyond 3 cycles behaves as a drop (40 ms on every frame, both ways: the VCU goes
SAFE and the MCU to safe torque off, each within 40 ms of the last valid frame it got); below it, control
continues (20 ms on every frame, both ways: no safe state, the speed held).

Why 20 ms for "below": when a delay d starts, the receiver sees one gap of 10 ms + d; the timeout needs
3 of its cycles without a valid frame. With d = 20 ms the frames land mid-way between the receivers'
ticks (the VCU ticks 5 ms after the plant), so the gap is two cycles whatever the jitter; with d = 25 ms
it would be a race.
"""

from __future__ import annotations

import time

import pytest

from evsil_harness import CRUISE_AFTER_S
from evsil_harness.fixtures import run_scenario
from evsil_harness.measure import Figure, require
from evsil_harness.reactions import (mcu_reaction_to_missing_commands, unexpected_safe_states,
                                     vcu_reaction_to_missing_plant_frames)

LIMIT_MS = 40.0
BELOW_S, BEYOND_S = 0.020, 0.040
DURATION_S = 1.0


def drive(delay):
    def run(b):
        b.wait_cruise()
        b.sleep_until(CRUISE_AFTER_S + 0.3)
        t = time.time()
        rule = b.gateway.delay(delay, source="both", duration=DURATION_S)
        time.sleep(DURATION_S + 1.0)  # the delay, then the recovery
        return {"t": t, "rule": rule}
    return run


def analyze_below(b, info):
    log = b.log("vcu")
    t_end = info["t"] + DURATION_S + 0.2
    speeds = [r["VehicleSpeed"] for r in log.of("ESC_State", after=info["t"], before=t_end) if r.e2e_ok]
    return {"unexpected": unexpected_safe_states(b, info["t"] - 1.5, t_end), "speed": (min(speeds), max(speeds)),
            "delayed": sum(1 for e in b.gateway_events() if e["rule"] == info["rule"]),
            "vcu": b.report("vcu"), "plant": b.report("plant"), "health": b.check_health()}


def analyze_beyond(b, info):
    ev = [e for e in b.gateway_events() if e["rule"] == info["rule"]]
    assert ev, "the gateway delayed nothing"
    return {"vcu": vcu_reaction_to_missing_plant_frames(b, ev[0]["t"]),
            "mcu": mcu_reaction_to_missing_commands(b, ev[0]["t"]), "delayed": len(ev), "health": b.check_health()}


@pytest.fixture(scope="module")
def below(tmp_path_factory):
    return run_scenario(tmp_path_factory, "delay-below", drive(BELOW_S), analyze_below, topology="gateway")


@pytest.fixture(scope="module")
def beyond(tmp_path_factory):
    return run_scenario(tmp_path_factory, "delay-beyond", drive(BEYOND_S), analyze_beyond, topology="gateway")


def test_delay_below_3_cycles_control_continues(below):
    assert below["delayed"] >= 150, below["delayed"]
    assert not below["unexpected"], "\n".join(below["unexpected"])
    lo, hi = below["speed"]
    require("delay 20 ms", Figure("speed deviation from 30 km/h while delayed", max(30 - lo, hi - 30), unit="km/h",
                                  limit=2.0, detail="20 ms more dead time in the speed loop"))


def test_delay_beyond_3_cycles_behaves_as_a_drop(beyond):
    v, m = beyond["vcu"], beyond["mcu"]
    require("delay 40 ms", Figure("VCU zero torque after last valid plant frame", v.reaction_ms, limit=LIMIT_MS))
    require("delay 40 ms", Figure("MCU safe torque off after last valid VCU_MotorCmd", m.reaction_ms,
                                  limit=LIMIT_MS))
    assert v.status["VcuState"] == "SAFE" and v.flags["FaultMcuTimeout"] == 1, v.status
    assert v.degraded is not None, "the VCU never recovered once the delayed frames flowed again"


def test_no_crash_and_complete_logs(below, beyond):
    assert below["health"] and beyond["health"]
