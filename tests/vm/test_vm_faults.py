"""A subset of the fault campaign on real SocketCAN, with the harness (harness/evsil_harness)
on python-can's ``socketcan`` interface: its recorders, watchers, reactions and requirement figures.

* drop: the gateway between vcan0 (VCU) and vcan1 (plant) stops forwarding MCU_State for 0.3 s.
  Forwarding is the kernel's (can-gw, see vmbench.py: the Python gateway cannot keep up under
  emulation). Requirement: the VCU requests zero torque, and reports SAFE, within 40 ms of the
  last valid MCU_State it got; only the MCU timeout flag is set.
* spoof with invalid E2E: forged VCU_MotorCmd (250 Nm, wrong CRC) on the plant's bus after each
  real one. Requirement: every one is rejected (counted as a CRC error) and never applied; the
  gateway does not route it to the VCU's bus.
* freeze: the plant stopped (SIGSTOP) for 0.3 s, both nodes on vcan0. Requirement: the VCU requests
  zero torque and reports SAFE within 40 ms of the last valid plant frame.

The nodes run with ``RUST_LOG=error`` (see NODE_LOG: the VCU's warning in its reacting tick
costs milliseconds under emulation). Reaction times are differences of kernel receive times in
one recorder's log. A run where the reacting node was off its 10 ms grid is a platform stall
(the harness's ``PlatformStall``) and is repeated; when every attempt stalls the timing
requirement is reported NOT VERIFIED (vmlib.not_verified). What does not depend on timing
(what the gateway dropped, log completeness, CRC counts) is judged on every outcome.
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
#: The plant's scenario length: long enough for a fault script's start-up (Python imports take
#: 10 to 20 s under emulation); the bench stops both nodes as soon as the scenario's checks are done.
BENCH_S = 120.0


#: The nodes' log level in these scenarios. At the default (warn) the VCU logs "VCU enters SAFE"
#: inside the very tick that reacts, before that tick's frames are sent; under emulation that
#: formatting and write took 5 to 20 ms (tick work max 10-20 ms against a p50 of 0.5 ms), so the
#: reaction frame itself left late and every attempt was a platform stall. The limit is the same.
NODE_LOG = "error"


@pytest.fixture(scope="module")
def harness(vcan):
    """The harness on SocketCAN (imports python-can and cantools: seconds under emulation)."""
    mp = pytest.MonkeyPatch()
    mp.setenv("RUST_LOG", NODE_LOG)
    try:
        yield _harness()
    finally:
        mp.undo()


def _harness():
    from evsil_harness import CRUISE_AFTER_S, Bench, Log, measure, reactions

    from vmbench import VmBench, dropped_frames, forwarded_counts, forwarding_delays_ms

    class H:
        pass

    h = H()
    h.CRUISE_AFTER_S, h.Bench, h.Log, h.measure, h.reactions = CRUISE_AFTER_S, Bench, Log, measure, reactions
    h.VmBench, h.dropped_frames, h.forwarded_counts = VmBench, dropped_frames, forwarded_counts
    h.forwarding_delays_ms = forwarding_delays_ms
    figure("fault subset", "node log level (RUST_LOG)", NODE_LOG)
    return h


def attempts(h, tmp_path_factory, name: str, make, drive, analyze):
    """Runs the scenario until an attempt is not a platform stall; NOT VERIFIED if all are.

    ``analyze(bench, info, out)`` fills ``out``: first what does not depend on timing (log
    completeness, what the gateway dropped, counters), then the timing checks, which raise
    ``PlatformStall``. The last attempt's ``out`` is returned either way, so the tests of the
    timing-independent facts judge it even when every attempt stalled.
    """
    stalls: list[str] = []
    out: dict = {}
    for n in range(1, ATTEMPTS + 1):
        b = make(tmp_path_factory.mktemp(f"{name}-{n}", numbered=False))
        out = {"attempts": n, "stalls": stalls}
        try:
            with b:
                info = drive(b)
            analyze(b, info, out)
            return out
        except h.measure.PlatformStall as e:
            stalls.append(f"attempt {n}: {e}")
            h.measure.STALLS.append(f"{name}: {e}")
            print(f"{name}: platform stall, repeating: {e}")
    out["not_verified"] = stalls
    return out


def judged(r: dict, what: str) -> dict:
    """For a timing requirement: NOT VERIFIED when every attempt stalled."""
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
        # SAFE, then DEGRADED 10 valid cycles after the frames return: read from the logs afterwards
        # (a watcher could miss a state that lasts some cycles when the emulated CPU is busy).
        time.sleep(FAULT_S + 2.0)
        return {"rule": b.gateway.rule(rule)}

    def analyze(b, info, out):
        rule = info["rule"]
        gone, unexplained = h.dropped_frames(b, "MCU_State", rule)
        out.update(rule=rule, gone=gone, unexplained=unexplained, counts=h.forwarded_counts(b),
                   delay_ms=h.forwarding_delays_ms(b), health=b.check_health(), vcu=b.report("vcu"))
        assert gone, "the gateway dropped no MCU_State"
        r = h.reactions.vcu_reaction_to_missing_plant_frames(b, gone[0].t, names=("MCU_State",))
        out["r"] = r

    return attempts(h, tmp_path_factory, "drop-mcu-state", lambda d: h.VmBench(d, duration=BENCH_S), drive, analyze)


def test_gateway_drop_removes_exactly_the_rule_window(dropped):
    d = dropped
    rule, gone = d["rule"], d["gone"]
    # Only frames sent while the rule was deleted (kernel receive times and the wall clock of the
    # cangw calls are the same clock), every one of them (10 ms cycle).
    assert not d["unexplained"], f"MCU_State lost outside the fault: {[f'{g.t:.6f}' for g in d['unexplained']]}"
    # Certainly without the rule from t_start to t_restore: a frame every 10 ms, one may straddle.
    assert len(gone) >= int((rule.t_restore - rule.t_start) / 0.010) - 1, (len(gone), rule)
    dl = sorted(d["delay_ms"])
    figure("drop through can-gw", "forwarding delay vcan1 -> vcan0 (kernel stamps) median / p99 / max",
           f"{dl[len(dl) // 2]:.3f} / {dl[int(len(dl) * 0.99)]:.3f} / {dl[-1]:.3f}", "ms", f"{len(dl)} frames")
    figure("drop through can-gw", "MCU_State frames dropped", len(gone), "frames",
           f"{rule.t_end - rule.t_start:.3f} s without the rule (asked: {FAULT_S} s; cangw calls are slow here)")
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
    d = dropped
    for node, c in d["health"].items():
        assert c["log"] == c["reports"], (node, c)
    assert d["vcu"]["counters"]["safe_state_entries"] >= 1, d["vcu"]["counters"]


# -- spoof with invalid E2E ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def spoofed(harness, tmp_path_factory):
    h = harness

    def drive(b):
        _cruise(h, b)
        t = time.monotonic()
        summary = b.fault_script("spoof", "--bus", b.urls["plant"], "--e2e", "invalid", "--set",
                                 "MotorTorqueReq=250", "--set", "MotorMode=DRIVE", "--duration", SPOOF_S,
                                 timeout=90)
        summary["script_s"] = time.monotonic() - t
        time.sleep(1.0)
        return summary

    def analyze(b, summary, out):
        log = b.log("plant")
        forged = {bytes.fromhex(hx) for _, hx in summary["frames"]}
        t_first = summary["first_t"] - 0.05
        spoofed = [r for r in log.of("VCU_MotorCmd", after=t_first) if r.data in forged]
        out.update(summary=summary, spoofed=spoofed, plant=b.report("plant"), health=b.check_health(),
                   on_vcu_bus=[r for r in b.log("vcu").of("VCU_MotorCmd") if r.data in forged])
        legit = h.Log([r for r in log.records
                       if not (r.name == "VCU_MotorCmd" and r.data in forged and r.t > t_first)], log.path)
        # The plant's ticks while forged frames came (and the one after): each follows the real commands.
        t_last = max(t for t, _ in summary["frames"]) + 0.02
        # recent=3: under emulation a plant tick can wake milliseconds late and send its MCU_State after
        # a command it did not drain; a forged 250 Nm (not in `legit`) is still never matched.
        checked, bad = h.reactions.plant_follows_commands(legit, t_first, before=t_last, t0=b.t0, recent=3)
        vgrid = h.measure.grid_of(b.log("vcu"), "vcu", b.t0)
        late = [f"VCU_MotorCmd {cmd.t:.6f} {vgrid.lateness(cmd.t) * 1e3:.1f} ms late" for _, cmd in bad
                if vgrid.lateness(cmd.t) > h.measure.GRID_TOLERANCE_S]
        if late:
            # A command that left the VCU late reaches the plant's tick boundary: which tick takes it is chance.
            raise h.measure.PlatformStall(f"plant ticks not following the commands after a late VCU: {late}")
        unexpected = h.reactions.unexpected_safe_states(b, t_first - 0.1, t_first + SPOOF_S + 0.5)
        out.update(checked=checked, applied=bad, unexpected=unexpected)

    return attempts(h, tmp_path_factory, "spoof-invalid", lambda d: h.VmBench(d, duration=BENCH_S), drive, analyze)


def test_spoof_with_invalid_e2e_is_rejected_and_counted(spoofed, harness):
    s = spoofed
    n = s["summary"]["sent"]
    # The spoofer follows every real VCU_MotorCmd in Python; under emulation it keeps up with fewer.
    figure("spoof invalid E2E", "spoof.py run time (start-up included)", round(s["summary"]["script_s"], 1), "s",
           f"{n} forged frames")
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
    assert s["checked"] >= 0.8 * SPOOF_S / 0.010, f"only {s['checked']} plant ticks checked during the spoof"
    m = harness.measure
    m.require("vm: spoof invalid E2E", m.Figure("plant ticks applying a forged torque", len(s["applied"]),
                                                unit="cycles", limit=0, op="==",
                                                detail="; ".join(f"{a!r} after {c!r}" for a, c in s["applied"][:2])))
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
        time.sleep(2.0)
        return {"t": t}

    def analyze(b, info, out):
        out.update(health=b.check_health(), vcu=b.report("vcu"))
        r = h.reactions.vcu_reaction_to_missing_plant_frames(b, info["t"])
        out["r"] = r

    return attempts(h, tmp_path_factory, "freeze-plant",
                    lambda d: h.VmBench(d, topology="direct", duration=BENCH_S), drive, analyze)


def test_freeze_of_the_plant_vcu_safe_within_40ms(frozen, harness):
    r = judged(frozen, "freeze of the plant: VCU safe within 40 ms")["r"]
    m = harness.measure
    m.require("vm: plant missing (freeze)", m.Figure("VCU zero torque after last valid plant frame",
                                                     r.reaction_ms, limit=LIMIT_MS,
                                                     detail=f"last {r.last.name} at {r.last.t:.6f}"))
    m.require("vm: plant missing (freeze)", m.Figure("VcuState SAFE after last valid plant frame", r.state_ms,
                                                     limit=LIMIT_MS))
    assert r.react["MotorMode"] == "SAFE_OFF"
    # The reason for SAFE is in its first VcuState SAFE frame; every missing message's flag is set
    # within the limit of that message's own last frame (a freeze between two frame writes leaves
    # one message a cycle fresher).
    assert any(r.flags[f] for f in ("FaultMcuTimeout", "FaultBmsTimeout", "FaultEscTimeout")), r.status
    for flag, t_ms in r.flag_ms.items():
        assert t_ms is not None and t_ms <= LIMIT_MS, (flag, r.flag_ms)


def test_freeze_of_the_plant_no_crash_and_complete_logs(frozen):
    for node, c in frozen["health"].items():
        assert c["log"] == c["reports"], (node, c)
    assert frozen["vcu"]["counters"]["safe_state_entries"] >= 1, frozen["vcu"]["counters"]
