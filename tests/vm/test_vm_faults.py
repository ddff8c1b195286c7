"""A subset of the fault campaign on real SocketCAN, with the harness (tests/python/evsil_harness)
on python-can's ``socketcan`` interface: its recorders, watchers, reactions and requirement figures.

* drop: the gateway between vcan0 (VCU) and vcan1 (plant) stops forwarding MCU_State for 0.3 s.
  Forwarding is the kernel's (can-gw, see kernelgw.py: the Python gateway cannot keep up under
  emulation). Requirement: the VCU requests zero torque, and reports SAFE, within 40 ms of the
  last valid MCU_State it got; only the MCU timeout flag is set.
* spoof with invalid E2E: forged VCU_MotorCmd (250 Nm, wrong CRC) on the plant's bus after each
  real one. Requirement: every one is rejected (counted as a CRC error) and never applied; the
  gateway does not route it to the VCU's bus.
* freeze: the plant stopped (SIGSTOP) for 0.3 s, both nodes on vcan0. Requirement: the VCU requests
  zero torque and reports SAFE within 40 ms of the last valid plant frame.

Reaction times are differences of kernel receive times in one recorder's log. A run where the
reacting node was off its 10 ms grid is a platform stall (the harness's ``PlatformStall``) and is
repeated; when every attempt stalls the requirement is reported NOT VERIFIED (vmlib.not_verified).
"""

from __future__ import annotations

import time

import pytest

import vmlib
from vmlib import figure

LIMIT_MS = 40.0
FAULT_S = 0.3
SPOOF_S = 0.5
ATTEMPTS = 3


@pytest.fixture(scope="module")
def harness(vcan):
    """The harness on SocketCAN (imports python-can and cantools: seconds under emulation)."""
    from evsil_harness import CRUISE_AFTER_S, Bench, Log, measure, reactions

    from kernelgw import KernelGatewayBench, dropped_frames, forwarded_counts

    class H:
        pass

    h = H()
    h.CRUISE_AFTER_S, h.Bench, h.Log, h.measure, h.reactions = CRUISE_AFTER_S, Bench, Log, measure, reactions
    h.KernelGatewayBench, h.dropped_frames, h.forwarded_counts = KernelGatewayBench, dropped_frames, forwarded_counts
    return h


def attempts(h, tmp_path_factory, name: str, make, drive, analyze):
    """Runs the scenario until an attempt is not a platform stall; NOT VERIFIED if all are."""
    stalls = []
    for n in range(1, ATTEMPTS + 1):
        b = make(tmp_path_factory.mktemp(f"{name}-{n}", numbered=False))
        try:
            with b:
                info = drive(b)
            result = analyze(b, info)
            result["attempts"] = n
            result["stalls"] = stalls
            return result
        except h.measure.PlatformStall as e:
            stalls.append(f"attempt {n}: {e}")
            h.measure.STALLS.append(f"{name}: {e}")
            print(f"{name}: platform stall, repeating: {e}")
    return {"not_verified": stalls}


def judged(r: dict, what: str) -> dict:
    if "not_verified" in r:
        vmlib.not_verified(what, r["not_verified"])
    return r


def _cruise(h, b) -> None:
    b.wait_cruise(timeout=15)
    b.sleep_until(h.CRUISE_AFTER_S + 0.3)


# -- drop through the gateway -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def dropped(harness, tmp_path_factory):
    h = harness

    def drive(b):
        _cruise(h, b)
        rule = b.gateway.drop(source="plant", ids=["MCU_State"], duration=FAULT_S)
        b.expect("VCU_Status", {"VcuState": "SAFE"}, timeout=3)
        b.expect("VCU_Status", {"VcuState": "DEGRADED"}, timeout=5)
        return {"rule": b.gateway.rule(rule)}

    def analyze(b, info):
        rule = info["rule"]
        gone = h.dropped_frames(b, "MCU_State")
        assert gone, "the gateway dropped no MCU_State"
        r = h.reactions.vcu_reaction_to_missing_plant_frames(b, gone[0].t, names=("MCU_State",))
        return {"r": r, "rule": rule, "gone": gone, "counts": h.forwarded_counts(b), "health": b.check_health(),
                "vcu": b.report("vcu")}

    return attempts(h, tmp_path_factory, "drop-mcu-state", lambda d: h.KernelGatewayBench(d), drive, analyze)


def test_gateway_drop_removes_exactly_the_rule_window(dropped):
    d = judged(dropped, "drop MCU_State through the gateway")
    rule, gone = d["rule"], d["gone"]
    # Only frames inside the window the rules were deleted for (kernel times vs the wall clock of the
    # cangw calls: the same clock).
    assert all(rule.t_call <= g.t <= rule.t_end for g in gone), (rule, [g.t for g in gone])
    assert len(gone) >= int((FAULT_S - 0.05) / 0.010), f"{len(gone)} MCU_State dropped in {FAULT_S} s"
    figure("drop through can-gw", "MCU_State frames dropped", len(gone), "frames",
           f"{rule.t_end - rule.t_start:.3f} s without the rule")
    for name, (src, dst) in d["counts"].items():
        if name == "MCU_State":
            assert src - dst == len(gone), (name, src, dst)
        else:
            assert src == dst, f"{name}: {src} on its sender's bus, {dst} forwarded"


def test_gateway_drop_vcu_zero_torque_within_40ms(dropped, harness):
    r = judged(dropped, "drop MCU_State: VCU zero torque within 40 ms")["r"]
    m = harness.measure
    m.require("vm: plant missing (drop, can-gw)", m.Figure("VCU zero torque after last valid plant frame",
                                                           r.reaction_ms, limit=LIMIT_MS,
                                                           detail=f"last {r.last.name} at {r.last.t:.6f}"))
    m.require("vm: plant missing (drop, can-gw)", m.Figure("VcuState SAFE after last valid plant frame",
                                                           r.state_ms, limit=LIMIT_MS))
    assert r.react["MotorMode"] == "SAFE_OFF"
    assert (r.flags["FaultMcuTimeout"], r.flags["FaultBmsTimeout"], r.flags["FaultEscTimeout"]) == (1, 0, 0), \
        r.status


def test_gateway_drop_no_crash_and_complete_logs(dropped):
    d = judged(dropped, "drop MCU_State: logs")
    for node, c in d["health"].items():
        assert c["log"] == c["reports"], (node, c)
    assert d["vcu"]["counters"]["safe_entries"] >= 1


# -- spoof with invalid E2E ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def spoofed(harness, tmp_path_factory):
    h = harness

    def drive(b):
        _cruise(h, b)
        summary = b.fault_script("spoof", "--bus", b.urls["plant"], "--e2e", "invalid", "--set",
                                 "MotorTorqueReq=250", "--set", "MotorMode=DRIVE", "--duration", SPOOF_S,
                                 timeout=90)
        time.sleep(1.0)
        return summary

    def analyze(b, summary):
        log = b.log("plant")
        forged = {bytes.fromhex(hx) for _, hx in summary["frames"]}
        t_first = summary["first_t"] - 0.05
        spoofed = [r for r in log.of("VCU_MotorCmd", after=t_first) if r.data in forged]
        legit = h.Log([r for r in log.records
                       if not (r.name == "VCU_MotorCmd" and r.data in forged and r.t > t_first)], log.path)
        checked, bad = h.reactions.plant_follows_commands(legit, log.start, t0=b.t0)
        unexpected = h.reactions.unexpected_safe_states(b, t_first - 0.1, t_first + SPOOF_S + 0.5)
        on_vcu_bus = [r for r in b.log("vcu").of("VCU_MotorCmd") if r.data in forged]
        return {"summary": summary, "spoofed": spoofed, "checked": checked, "applied": bad,
                "unexpected": unexpected, "on_vcu_bus": on_vcu_bus, "plant": b.report("plant"),
                "health": b.check_health()}

    return attempts(h, tmp_path_factory, "spoof-invalid", lambda d: h.KernelGatewayBench(d), drive, analyze)


def test_spoof_with_invalid_e2e_is_rejected_and_counted(spoofed, harness):
    s = judged(spoofed, "spoof with invalid E2E")
    n = s["summary"]["sent"]
    # The spoofer follows every real VCU_MotorCmd in Python; under emulation it keeps up with fewer.
    assert n >= 10, f"the spoofer sent only {n} frames in {SPOOF_S} s"
    assert len(s["spoofed"]) == n, f"{n} forged frames sent, {len(s['spoofed'])} on the plant's bus"
    c = s["plant"]["counters"]
    m = harness.measure
    m.record("vm: spoof invalid E2E", m.Figure("forged frames rejected (CRC)", c["e2e_crc_error"], unit="frames",
                                               limit=n, op="=="))
    assert c["e2e_crc_error"] == n, f"{n} forged frames, the plant counted {c['e2e_crc_error']} CRC errors: {c}"
    assert not s["on_vcu_bus"], f"the gateway routed {len(s['on_vcu_bus'])} forged VCU_MotorCmd to the VCU"


def test_spoof_with_invalid_e2e_is_never_applied(spoofed, harness):
    s = judged(spoofed, "spoof with invalid E2E: never applied")
    assert s["checked"] >= 100, s["checked"]
    m = harness.measure
    m.require("vm: spoof invalid E2E", m.Figure("plant ticks applying a forged torque", len(s["applied"]),
                                                unit="cycles", limit=0, op="=="))
    assert not s["unexpected"], "\n".join(s["unexpected"])
    for node, c in s["health"].items():
        assert c["log"] == c["reports"], (node, c)


# -- freeze of the plant ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def frozen(harness, tmp_path_factory):
    h = harness

    def drive(b):
        _cruise(h, b)
        t, _ = b.freeze("plant", FAULT_S)
        b.expect("VCU_Status", {"VcuState": "DEGRADED"}, timeout=5)
        return {"t": t}

    def analyze(b, info):
        r = h.reactions.vcu_reaction_to_missing_plant_frames(b, info["t"])
        return {"r": r, "health": b.check_health(), "vcu": b.report("vcu")}

    return attempts(h, tmp_path_factory, "freeze-plant",
                    lambda d: h.Bench(d, topology="direct", transport="socketcan"), drive, analyze)


def test_freeze_of_the_plant_vcu_safe_within_40ms(frozen, harness):
    r = judged(frozen, "freeze of the plant: VCU safe within 40 ms")["r"]
    m = harness.measure
    m.require("vm: plant missing (freeze)", m.Figure("VCU zero torque after last valid plant frame",
                                                     r.reaction_ms, limit=LIMIT_MS,
                                                     detail=f"last {r.last.name} at {r.last.t:.6f}"))
    m.require("vm: plant missing (freeze)", m.Figure("VcuState SAFE after last valid plant frame", r.state_ms,
                                                     limit=LIMIT_MS))
    assert r.react["MotorMode"] == "SAFE_OFF"
    assert (r.flags["FaultMcuTimeout"], r.flags["FaultBmsTimeout"], r.flags["FaultEscTimeout"]) == (1, 1, 1), \
        r.status
    for node, c in frozen["health"].items():
        assert c["log"] == c["reports"], (node, c)
