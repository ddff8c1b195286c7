"""Corrupted frames: the gateway flips bit 30 (a high bit of the torque / speed value) in every second
VCU_MotorCmd going to the plant and every second ESC_State going to the VCU, for 1 s. The CRC is left
as it was.

Requirement: every corrupted frame is rejected and counted; no corrupted value ever reaches the model.

And as a user meets it: `evsil run accel-50 --realtime` with VCU_MotorCmd frames of a wrong CRC sent onto
its bus; the rejections the plant counted reach summary.json (`e2e_rejected.plant`), not only plant.json.
"""

from __future__ import annotations

import json
import os
import subprocess
import time

import pytest

from evsil_harness import CRUISE_AFTER_S, e2e
from evsil_harness.bench import UDP_URLS, load_db
from evsil_harness.fixtures import run_scenario, transport_skip_reason
from evsil_harness.paths import ROOT, binary
from evsil_harness.udpbus import open_bus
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
    # The report's total is the sum of the typed statistics, the plant's rejections included.
    motor = run["plant"]["stats"]["e2e"]["VCU_MotorCmd"]
    assert motor["crc_error"] == n, motor
    assert run["plant"]["e2e_rejected"] == c["e2e_rejected"] == n, (run["plant"]["e2e_rejected"], c)


def test_every_corrupted_plant_frame_is_rejected_and_counted(run):
    n = len(run["esc_events"])
    assert n >= 40, f"only {n} ESC_State corrupted"
    assert run["esc_bad_on_bus"] == n
    c = run["vcu"]["counters"]
    require("corrupt", Figure("corrupted ESC_State rejected by the VCU", c["e2e_crc_error"], unit="frames",
                              limit=n, op="=="))
    assert run["vcu"]["e2e_rejected"] == n, (run["vcu"]["e2e_rejected"], c)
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


# -- as a user: `evsil run --realtime`, wrong-CRC commands onto its bus, summary.json --------------------
BAD_FRAMES = 40


@pytest.fixture(scope="module")
def user_run(tmp_path_factory):
    reason = transport_skip_reason("direct")
    if reason:
        pytest.skip(reason)
    if os.environ.get("EVSIL_TEST_TRANSPORT", "udp") != "udp":
        pytest.skip("evsil run's bus here is UDP")
    out = tmp_path_factory.mktemp("corrupt-user") / "run"
    url = UDP_URLS["vcu"]
    db = load_db()
    bus = open_bus(url)
    try:
        proc = subprocess.Popen([binary("evsil"), "run", "accel-50", "--realtime", "--quiet", "--bus", url,
                                 "--out", out], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True)
        try:
            # Wait for the plant to be up (its MCU_State on the bus), then 40 commands with a wrong CRC.
            mcu_id = db.get_message_by_name("MCU_State").frame_id
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline:
                m = bus.recv(timeout=0.5)
                if m is not None and m.arbitration_id == mcu_id:
                    break
            else:
                pytest.fail("no MCU_State from `evsil run` within 20 s")
            tx = e2e.E2eSender(db, "VCU_MotorCmd", counter=0)
            for _ in range(BAD_FRAMES):
                bus.send(tx.frame(MotorMode="DRIVE", MotorTorqueReq=250.0, crc="wrong"))
                time.sleep(0.01)
            text, _ = proc.communicate(timeout=120)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    finally:
        bus.shutdown()
    summary = json.loads((out / "summary.json").read_text())
    plant = json.loads((out / "plant.json").read_text())
    return {"summary": summary, "plant": plant, "output": text, "code": proc.returncode}


def test_plant_rejections_reach_the_summary(user_run):
    s, p = user_run["summary"], user_run["plant"]
    counted = p["counters"]["e2e_crc_error"]
    assert counted == BAD_FRAMES, (p["counters"], user_run["output"])
    require("corrupt (evsil run)", Figure("plant E2E rejections in summary.json", s["e2e_rejected"]["plant"],
                                          unit="frames", limit=counted, op="==",
                                          detail=f"{BAD_FRAMES} wrong-CRC VCU_MotorCmd sent, the plant counted "
                                                 f"{counted} CRC errors"))
    assert s["e2e_rejected"]["plant"] == p["e2e_rejected"] == counted, (s["e2e_rejected"], p["e2e_rejected"])
    assert p["stats"]["e2e"]["VCU_MotorCmd"]["crc_error"] == BAD_FRAMES, p["stats"]
    assert s["e2e_rejected"]["vcu"] == 0, s["e2e_rejected"]
