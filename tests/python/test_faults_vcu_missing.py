"""VCU commands missing (the gateway drops the VCU's frames; the VCU is frozen; the VCU is killed).

Requirement: the MCU goes to safe torque off within 40 ms (of the last valid
VCU_MotorCmd it could see); when the (restarted) VCU sends valid commands
again, the plant follows them. Measured on the plant's bus.
"""

from __future__ import annotations

import time

import pytest

from evsil_harness import CRUISE_AFTER_S
from evsil_harness.fixtures import run_scenario
from evsil_harness.measure import Figure, require
from evsil_harness.reactions import mcu_reaction_to_missing_commands, mcu_resume, plant_follows_commands

LIMIT_MS = 40.0
GONE_S = 0.3


def _settle(b):
    b.expect("MCU_State", {"McuState": "RUN"}, timeout=3)
    b.expect("VCU_Status", {"VcuState": "DRIVE"}, timeout=4)
    time.sleep(1.0)


def drop_vcu_frames(b):
    b.wait_cruise()
    b.sleep_until(CRUISE_AFTER_S + 0.3)
    rule = b.gateway.drop(source="vcu", duration=GONE_S)
    b.expect("MCU_State", {"McuState": "SAFE_TORQUE_OFF"}, timeout=2)
    _settle(b)
    return {"rule": rule}


def freeze_vcu(b):
    b.wait_cruise()
    b.sleep_until(CRUISE_AFTER_S + 0.3)
    t, _ = b.freeze("vcu", GONE_S)
    _settle(b)
    return {"t": t}


def kill_and_restart_vcu(b):
    b.wait_cruise()
    b.sleep_until(CRUISE_AFTER_S + 0.3)
    t = b.kill("vcu")
    time.sleep(GONE_S)
    b.restart("vcu")
    _settle(b)
    return {"t": t}


def analyze(b, info):
    if "rule" in info:
        ev = [e for e in b.gateway_events() if e["rule"] == info["rule"]]
        assert ev, "the gateway dropped nothing"
        t = ev[0]["t"]
    else:
        t = info["t"]
    r = mcu_reaction_to_missing_commands(b, t)
    r.resume, r.resume_predicted, r.resumed = mcu_resume(r.log, r.sto.t)
    r.followed = plant_follows_commands(r.log, r.resumed.t, t0=b.t0) if r.resumed is not None else (0, [])
    r.health = b.check_health()
    r.plant = b.report("plant")
    return r


@pytest.fixture(scope="module", params=["drop", "freeze", "kill"])
def run(request, tmp_path_factory):
    drive, topology = {"drop": (drop_vcu_frames, "gateway"), "freeze": (freeze_vcu, "direct"),
                       "kill": (kill_and_restart_vcu, "direct")}[request.param]
    return run_scenario(tmp_path_factory, f"vcu-missing-{request.param}", drive, analyze, topology=topology), \
        request.param


def test_mcu_safe_torque_off_within_40ms(run):
    r, how = run
    require(f"VCU missing ({how})", Figure("MCU safe torque off after last valid VCU_MotorCmd", r.reaction_ms,
                                            limit=LIMIT_MS, detail=f"last command at {r.last.t:.6f}"))
    assert r.sto["MotorTorque"] == 0.0, f"torque in safe torque off: {r.sto!r}"
    assert r.plant["counters"]["safe_entries_timeout"] >= 1, r.plant["counters"]


def test_plant_follows_the_commands_again(run):
    r, how = run
    assert r.resumed is not None, f"the MCU never left safe torque off\n{r.log.tail('MCU_State')}"
    require(f"VCU missing ({how})", Figure("plant ticks from the first valid command to resume", r.resume,
                                            unit="cycles", limit=r.resume_predicted, op="==",
                                            detail="2 valid cycles, predicted from the log"))
    checked, bad = r.followed
    assert checked >= 50, f"only {checked} plant ticks to compare after the resume"
    assert not bad, (f"{len(bad)} of {checked} plant ticks did not apply the last valid command, e.g.\n"
                     + "\n".join(f"  {m!r}\n   after {c!r}" for m, c in bad[:3]))


def test_no_crash_and_complete_logs(run):
    r, how = run
    assert r.health, "no counts"
