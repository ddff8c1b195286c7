"""Out-of-range command: the gateway rewrites every forwarded VCU_MotorCmd to MotorTorqueReq = 3000 Nm
(the DBC allows +-500, the motor about 294 at 30 km/h) for 0.5 s, with the real counter and a recomputed
CRC, so E2E cannot catch it.

Requirement: clamped to the motor's capability, counted.
"""

from __future__ import annotations

import time

import pytest

from evsil_harness import CRUISE_AFTER_S
from evsil_harness.fixtures import run_scenario
from evsil_harness.measure import Figure, record, require
from evsil_harness.reactions import plant_cycles, unexpected_safe_states

VALUE_NM = 3000.0
RANGE_S = 0.5


def drive(b):
    b.wait_cruise()
    b.sleep_until(CRUISE_AFTER_S + 0.3)
    t = time.time()
    rule = b.fault_script("range", "--control", b.control, "--value", VALUE_NM, "--duration", RANGE_S)["rule"]
    time.sleep(RANGE_S + 1.3)  # past the next SIL_PlantRejects (once a second)
    return {"t": t, "rule": rule}


def analyze(b, info):
    log = b.log("plant")
    rewritten = {bytes.fromhex(e["out"]) for e in b.gateway_events() if e["rule"] == info["rule"]}
    ticks = []  # plant ticks whose commands were rewritten, with the tick before (capability published)
    prev = None
    for m, _ in plant_cycles(log):
        if prev is not None:
            cmds = log.of("VCU_MotorCmd", after=prev.t, before=m.t)
            if cmds and all(c.data in rewritten for c in cmds):
                ticks.append((prev, m))
        prev = m
    rejects = log.last("SIL_PlantRejects")
    return {"rewritten": rewritten, "ticks": ticks, "plant": b.report("plant"), "health": b.check_health(),
            "rejects": rejects, "on_bus": log.count("VCU_MotorCmd", lambda r: r.data in rewritten),
            "unexpected": unexpected_safe_states(b, info["t"] - 1.5, info["t"] + RANGE_S + 0.5)}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return run_scenario(tmp_path_factory, "range", drive, analyze, topology="gateway")


def test_out_of_range_command_is_clamped_to_the_capability(run):
    ticks = run["ticks"]
    assert len(ticks) >= 30, f"only {len(ticks)} plant ticks got a rewritten command"
    worst = max(m["MotorTorque"] - prev["MotorTorqueMaxDrive"] for prev, m in ticks)
    low = min(m["MotorTorque"] - prev["MotorTorqueMaxDrive"] for prev, m in ticks)
    require("range", Figure("torque applied above the published capability", worst, unit="Nm", limit=2.5,
                            detail=f"3000 Nm asked; capability {ticks[0][0]['MotorTorqueMaxDrive']:.0f} Nm"))
    assert low >= -2.5, f"a rewritten command was not applied at the capability ({low:.1f} Nm below)"
    assert all(m["McuState"] == "RUN" for _, m in ticks)
    assert not run["unexpected"], "\n".join(run["unexpected"])


def test_out_of_range_command_is_counted(run):
    c = run["plant"]["counters"]
    n = len(run["ticks"])
    record("range", Figure("plant ticks with a 3000 Nm command", n, unit="cycles"))
    require("range", Figure("commands counted as clamped", c["cmd_clamped"], unit="cycles", limit=n, op="=="))
    r = run["rejects"]
    assert r is not None and r["PlantCmdClamped"] == c["cmd_clamped"], (r, c["cmd_clamped"])


def test_no_crash_and_complete_logs(run):
    assert run["health"]
