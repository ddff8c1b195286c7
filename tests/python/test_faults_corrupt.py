"""Corrupted frames: the gateway flips bit 30 (a high bit of the torque / speed value) in every second
VCU_MotorCmd going to the plant and every second ESC_State going to the VCU, for 1 s. The CRC is left
as it was.

Requirement: every corrupted frame is rejected and counted; no corrupted value ever reaches the model.
"""

from __future__ import annotations

import time

import pytest

from evsil_harness import CRUISE_AFTER_S
from evsil_harness.fixtures import run_scenario
from evsil_harness.measure import Figure, require
from evsil_harness.reactions import plant_follows_commands, unexpected_safe_states

CORRUPT_S = 1.0


def drive(b):
    b.wait_cruise()
    b.sleep_until(CRUISE_AFTER_S + 0.3)
    t = time.time()
    cmd = b.gateway.corrupt(source="vcu", ids=["VCU_MotorCmd"], every=2, bits=[30], duration=CORRUPT_S)
    esc = b.gateway.corrupt(source="plant", ids=["ESC_State"], every=2, bits=[30], duration=CORRUPT_S)
    time.sleep(CORRUPT_S + 0.5)
    return {"t": t, "cmd": cmd, "esc": esc}


def analyze(b, info):
    ev = b.gateway_events()
    plant_log, vcu_log = b.log("plant"), b.log("vcu")
    out = {"info": info, "plant": b.report("plant"), "vcu": b.report("vcu"), "health": b.check_health()}
    out["cmd_events"] = [e for e in ev if e["rule"] == info["cmd"]]
    out["esc_events"] = [e for e in ev if e["rule"] == info["esc"]]
    out["cmd_bad_on_bus"] = plant_log.count("VCU_MotorCmd", lambda r: r.e2e_ok is False)
    out["esc_bad_on_bus"] = vcu_log.count("ESC_State", lambda r: r.e2e_ok is False)
    out["followed"] = plant_follows_commands(plant_log, plant_log.start, t0=b.t0)
    t_end = info["t"] + CORRUPT_S + 0.1
    out["crc_flag"] = vcu_log.count("VCU_Status", lambda s: s["FaultE2eCrc"] == 1, after=info["t"], before=t_end)
    out["unexpected"] = unexpected_safe_states(b, info["t"] - 1.5, t_end + 0.4)
    return out


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return run_scenario(tmp_path_factory, "corrupt", drive, analyze, topology="gateway")


def test_every_corrupted_command_is_rejected_and_counted(run):
    n = len(run["cmd_events"])
    assert n >= 40, f"only {n} commands corrupted"
    assert run["cmd_bad_on_bus"] == n, f"{n} corrupted, {run['cmd_bad_on_bus']} with a bad CRC on the plant's bus"
    c = run["plant"]["counters"]
    require("corrupt", Figure("corrupted VCU_MotorCmd rejected by the plant", c["e2e_crc_error"], unit="frames",
                              limit=n, op="=="))


def test_every_corrupted_plant_frame_is_rejected_and_counted(run):
    n = len(run["esc_events"])
    assert n >= 40, f"only {n} ESC_State corrupted"
    assert run["esc_bad_on_bus"] == n
    c = run["vcu"]["counters"]
    require("corrupt", Figure("corrupted ESC_State rejected by the VCU", c["rejected_crc"], unit="frames",
                              limit=n, op="=="))
    assert run["crc_flag"] > 0, "FaultE2eCrc never set while ESC_State frames were corrupted"


def test_no_corrupted_value_reaches_the_model(run):
    checked, bad = run["followed"]
    assert checked >= 200
    require("corrupt", Figure("plant ticks applying a corrupted command", len(bad), unit="cycles", limit=0,
                              op="==", detail="; ".join(repr(m) for m, _ in bad[:2])))
    # On the VCU's side the evidence is the count: every corrupted ESC_State was rejected by its E2E
    # check (test above), so none was decoded (ecu/src/node.rs decodes only E2E-OK frames).
    assert not run["unexpected"], "\n".join(run["unexpected"])


def test_no_crash_and_complete_logs(run):
    assert run["health"]
