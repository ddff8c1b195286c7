"""The harness's own pieces, without processes: E2E byte-exactness against the Rust hand vectors and
cantools, the checker model, log reading, expect()'s failure message, gateway rules, the stall witnesses
(one test runs `evsil tickprobe`)."""

from __future__ import annotations

import time

import can
import pytest

from evsil_harness import E2eSender, LogError, Record, Watcher, crc, crc8_j1850, e2e, read_log
from evsil_harness.bench import scenario_text
from evsil_harness.measure import Grid, PlatformStall, check_on_grid, retry_on_stall
from evsil_harness.canlog import Log


def test_crc_catalogue_value_and_rust_hand_vectors():
    assert crc8_j1850(b"123456789") == 0x4B
    # dbc/src/e2e.rs crc_hand_vectors
    assert crc(0x0000, bytes([0xAA]), 0) == 0xBE
    assert crc(0x00A0, bytes([0x00, 0x15, 0x7B, 0, 0, 0, 0, 0])) == 0xCE
    assert crc(0x00A1, bytes([0x00, 0x0E, 0xB9, 0x0B])) == 0x2A


def test_sender_frames_are_byte_exact_with_the_rust_sender(bench_db):
    # dbc/src/e2e.rs protected_frames_are_byte_exact
    m = E2eSender(bench_db, "VCU_MotorCmd", counter=5).payload(MotorMode="DRIVE", MotorTorqueReq=12.3)
    assert m == bytes([0xCE, 0x15, 0x7B, 0, 0, 0, 0, 0])
    b = E2eSender(bench_db, "VCU_BrakeCmd", counter=14).payload(HydBrakeTorqueReq=1500.5)
    assert b == bytes([0xA8, 0x0E, 0xB9, 0x0B, 0, 0, 0, 0])  # 8 bytes since SecOC (authenticator zero here)


def test_sender_counts_0_to_14_and_makes_wrong_frames_on_purpose(bench_db):
    tx = E2eSender(bench_db, "VCU_MotorCmd")
    counters = [e2e.counter_of(tx.payload(MotorTorqueReq=1.0)) for _ in range(17)]
    assert counters == list(range(15)) + [0, 1]
    bad = tx.payload(crc="wrong")
    assert not e2e.crc_ok(0xA0, bad) and e2e.counter_of(bad) == 2
    decoded = bench_db.decode_message("VCU_MotorCmd", tx.payload(counter=9, MotorTorqueReq=-42.5))
    assert decoded["VCU_MotorCmd_Counter"] == 9 and decoded["MotorTorqueReq"] == pytest.approx(-42.5)
    with pytest.raises(ValueError):
        E2eSender(bench_db, "SIL_Tick")


def test_checker_model_matches_the_rust_checker_states(bench_db):
    # dbc/src/e2e.rs checker_states
    tx = E2eSender(bench_db, "VCU_MotorCmd")
    f = lambda c: tx.payload(counter=c, MotorTorqueReq=12.3)  # noqa: E731
    chk = e2e.Checker(0xA0, 8)
    seq = [chk.check(f(c)) for c in (3, 4, 4, 6, 10, 11, 14, 0)]
    S = e2e.Status
    assert seq == [S.OK, S.OK, S.REPEATED, S.OK, S.WRONG_SEQUENCE, S.OK, S.WRONG_SEQUENCE, S.OK]
    assert chk.check(f(1)[:7]) == S.CRC_ERROR
    assert chk.check(tx.payload(counter=15)) == S.WRONG_SEQUENCE


def test_log_reader_decodes_and_refuses_bad_lines(tmp_path, bench_db):
    good = tmp_path / "good.log"
    payload = E2eSender(bench_db, "VCU_MotorCmd", counter=5).payload(MotorMode="DRIVE", MotorTorqueReq=12.3)
    good.write_text(f"(1700000000.000100) vcan0 0A0#{payload.hex().upper()}\n"
                    "(1700000000.010100) vcan0 123#DEADBEEF\n")
    log = read_log(good, bench_db)
    r = log.of("VCU_MotorCmd")[0]
    assert r.t == pytest.approx(1700000000.0001) and r.e2e_ok and r["MotorMode"] == "DRIVE"
    assert log.records[1].name is None and log.records[1].e2e_ok is None
    bad = tmp_path / "bad.log"
    bad.write_text("(1700000000.000100) vcan0 0A0#00\nthis is not a frame\n")
    with pytest.raises(LogError, match="line 2"):
        read_log(bad, bench_db)


class _ListBus(can.BusABC):
    def __init__(self, msgs):
        self._msgs = list(msgs)
        super().__init__(channel="list")

    def _recv_internal(self, timeout):
        if self._msgs:
            return self._msgs.pop(0), False
        time.sleep(min(timeout or 0.01, 0.01))
        return None, False

    def send(self, msg, timeout=None):
        self._msgs.append(msg)


def test_expect_returns_the_match_and_lists_what_it_saw(bench_db):
    tx = E2eSender(bench_db, "VCU_Status")
    bus = _ListBus([])
    w = Watcher(bus, bench_db, name="test")
    try:
        mark = w.mark()
        for state in ("INIT", "READY", "DRIVE"):
            bus.send(tx.frame(VcuState=state))
        got = w.expect("VCU_Status", {"VcuState": "DRIVE"}, timeout=2, since=mark)
        assert got["VcuState"] == "DRIVE"
        with pytest.raises(AssertionError) as e:
            w.expect("VCU_Status", lambda r: r["VcuState"] == "SAFE", timeout=0.2, since=mark)
        msg = str(e.value)
        assert "r[\"VcuState\"] == \"SAFE\"" in msg and "VcuState=READY" in msg and "VcuState=DRIVE" in msg
    finally:
        w.close()
        bus.shutdown()


def test_grid_check_flags_late_and_missing_ticks(bench_db):
    t0 = 1000.0
    tx = E2eSender(bench_db, "VCU_Status")
    times = [t0 + 0.0055 + 0.01 * k for k in range(10)]
    recs = [Record(t, 0xA2, tx.payload(), bench_db) for t in times]
    g = Grid(t0, 0.005)
    check_on_grid(Log(recs), "vcu", g, times[0], times[-1], "on time")
    late = recs[:5] + [Record(times[5] + 0.006, 0xA2, tx.payload(), bench_db)] + recs[6:]
    with pytest.raises(PlatformStall, match="late"):
        check_on_grid(Log(late), "vcu", g, times[0], times[-1] + 0.01, "late")
    with pytest.raises(PlatformStall, match="missing"):
        check_on_grid(Log(recs[:4] + recs[6:]), "vcu", g, times[0], times[-1], "missing")
    # Ticks skipped right at the start of the window: counted from the last tick before it.
    with pytest.raises(PlatformStall, match="slots 5..6 missing"):
        check_on_grid(Log(recs[:5] + recs[7:]), "vcu", g, times[4] + 0.001, times[-1], "skipped at the start")
    # A stalled tick thread catching up: its late tick lands 2 ms "early" in the next slot, then the
    # next one in the same slot (the freeze run of 2026-12-21 that reacted in 55 ms looked so).
    catch_up = recs[:5] + [Record(times[6] - 0.0019, 0xA2, tx.payload(), bench_db),
                           Record(times[6] + 0.0005, 0xA2, tx.payload(), bench_db)] + recs[7:]
    with pytest.raises(PlatformStall, match="slot 6 ticked twice"):
        check_on_grid(Log(catch_up), "vcu", g, times[4] + 0.001, times[-1], "catch-up")
    calls = []

    def flaky(a):
        calls.append(a)
        if a < 2:
            raise PlatformStall("stalled")
        return "ok"

    from evsil_harness import measure

    kept = list(measure.STALLS)
    try:
        assert retry_on_stall(flaky, 3) == "ok" and calls == [1, 2]
    finally:
        measure.STALLS[:] = kept


class _FakeWitness:
    """A witness that saw what the test says (steal over a 10 s attempt, the probe's worst wake-up)."""

    def __init__(self, steal_ms: float, probe_late_ms: float | None = None):
        self.steal, self.late, self.verdict = steal_ms, probe_late_ms, None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        from evsil_harness.machine import Verdict

        late = None if self.late is None else [(1000.0 + k, self.late) for k in range(3)]
        self.verdict = Verdict(10.0, self.steal, late, None if late is None else 0)


@pytest.mark.parametrize("steal,late,outcome", [
    (500.0, None, "not verified"),  # 5 % steal: the hypervisor took the CPU
    (0.0, 9.0, "not verified"),  # the bare timer thread woke 9 ms late, three times
    (0.0, 0.3, "fails"),  # the machine ran on time: the bench's own stall is a finding
    (50.0, 1.0, "fails"),  # 0.5 % steal and a punctual probe
])
def test_a_stall_is_not_verified_only_when_the_machine_itself_stalled(steal, late, outcome):
    from evsil_harness import measure
    from evsil_harness.measure import NotVerified

    def always(a):
        raise PlatformStall(f"attempt {a} off its grid")

    settled = []
    kept = list(measure.STALLS)
    try:
        with pytest.raises(AssertionError if outcome == "fails" else NotVerified) as e:
            retry_on_stall(always, 3, witness=lambda: _FakeWitness(steal, late), settle=lambda: settled.append(1))
        with pytest.raises(ValueError, match="at least 1"):
            retry_on_stall(always, 0, witness=lambda: _FakeWitness(steal, late))
    finally:
        measure.STALLS[:] = kept
    assert "attempt 3 off its grid" in str(e.value) and len(settled) == 2
    assert ("machine stalled" if outcome != "fails" else "machine on time") in str(e.value)


def test_a_verdict_names_the_probes_most_late_wake_up_not_its_latest():
    from evsil_harness.machine import Verdict

    # The worst (23.5 ms late, at 100 s) is not the most recent (0.2 ms late, at 101 s).
    v = Verdict(10.0, 0.0, [(100.0, 23.5), (101.0, 0.2)], 3)
    assert "evsil tickprobe beside it: worst wake-up 23.5 ms late, 3 of its 1 ms ticks skipped" in str(v), str(v)
    assert "latest" not in str(v), str(v)


def test_a_stall_with_a_window_counts_only_evidence_near_it():
    from evsil_harness.machine import Verdict

    # The probe woke 20 ms late at t = 100.000 s; 30 ms of steal between 200.0 and 200.1 s.
    v = Verdict(300.0, 30.0, [(100.0, 20.0), (150.0, 0.2)], 0, [(200.0, 200.1, 30.0), (250.0, 250.1, 0.0)])
    assert v.saw((100.010, 100.040))  # inside the late wake-up
    assert v.saw((100.060, 100.080))  # within the 50 ms margin
    assert not v.saw((150.0, 150.05))  # only a punctual wake-up there
    assert v.saw((199.98, 200.02)) and not v.saw((250.0, 250.05))  # steal where it was
    assert not v.saw((120.0, 121.0))  # the machine ran on time then: the stall is the bench's
    # Five wake-ups over the limit fill the probe's list: it cannot tell where else it was late.
    full = Verdict(300.0, 0.0, [(float(t), 6.0) for t in range(5)], 0)
    assert full.saw((120.0, 121.0))
    assert not Verdict(300.0, 0.0, [(float(t), 6.0) for t in range(4)], 0).saw((120.0, 121.0))
    # Without a window (a reaction that never came): one blip is not enough, repeated stalls are.
    assert not Verdict(10.0, 0.0, [(1.0, 30.0), (2.0, 1.0)], 0).saw(None)
    assert Verdict(10.0, 0.0, [(1.0, 30.0), (2.0, 5.0), (3.0, 8.0)], 0).saw(None)
    assert Verdict(10.0, 150.0, [], 0).saw(None)  # 1.5 % steal


def test_the_probe_witness_reads_evsil_tickprobe():
    from evsil_harness import machine, paths

    t0 = time.time()
    with machine.Witness(paths.binary("evsil")) as w:
        time.sleep(1.0)  # the probe must have started (and installed its SIGTERM handler)
    v = w.verdict
    assert v is not None and v.probe_late is not None and v.probe_misses is not None, v
    assert 0.9 < v.seconds < 10.0 and v.steal_ms >= 0.0
    # Its worst wake-ups are placed in wall-clock time, where the logs' stamps are.
    assert v.probe_late and all(t0 - 1.0 < t < time.time() + 1.0 for t, _ in v.probe_late), v.probe_late


def test_the_witnesses_see_a_real_machine_stall():
    """A real stall, not a described one: SCHED_FIFO bursts on every CPU (machine.StallingMachine) take
    the machine as a noisy host does; the probe beside them (at the harness's priority) wakes late in
    a burst, and a stall there is judged the machine's."""
    from evsil_harness import machine, paths

    with machine.Witness(paths.binary("evsil"), rt_priority=machine.PROBE_RT_PRIORITY) as w:
        time.sleep(0.3)  # the probe runs
        with machine.StallingMachine(seconds=1.0, burst_ms=30.0, every_s=0.3) as stall:
            if stall.refused:
                pytest.skip(f"SCHED_FIFO refused here ({stall.refused}): no real stall to make")
            time.sleep(1.3)
        time.sleep(0.2)
    v = w.verdict
    assert stall.bursts, "the busy loops reported no burst"
    assert v is not None and v.probe_max_late_ms is not None, v
    assert v.probe_max_late_ms > machine.LATE_MS, (v, stall.bursts)
    b = stall.bursts[0]
    assert v.saw((b, b + 0.030)), (v, v.probe_late, stall.bursts)


def test_gateway_rules_drop_delay_corrupt_rewrite(bench_db):
    from evsil_harness.gateway import Gateway

    gw = Gateway.__new__(Gateway)  # the rule engine alone, no sockets
    gw.db, gw.rules, gw._next_rule, gw.route_all = bench_db, [], 1, False
    gw.not_routed = {"vcu": 0, "plant": 0}
    gw._owned = {"vcu": {0xA0, 0xA1, 0xA2}, "plant": {0x120, 0x130, 0x140}}
    gw._events, gw._pending, gw._seq = None, [], 0
    gw._fv, gw._keys = {}, None  # SecOC freshness per command; the keys, loaded at the first rewrite
    gw._last_release = {"vcu": 0.0, "plant": 0.0}
    gw.forwarded = {"vcu": 0, "plant": 0}
    sent = []
    gw._send = lambda dest, item: sent.append((dest, item))
    tx = E2eSender(bench_db, "VCU_MotorCmd", counter=3)
    frame = tx.payload(MotorMode="DRIVE", MotorTorqueReq=15.0)
    gw.handle("vcu", 0.0, 0xA0, frame, frame, lambda b: b)
    assert sent == [("plant", frame)]
    gw.add_rule({"kind": "rewrite", "from": "vcu", "ids": ["VCU_MotorCmd"], "signal": "MotorTorqueReq",
                 "value": 3000.0, "duration": 5})
    gw.handle("vcu", 0.0, 0xA0, frame, frame, lambda b: b)
    out = sent[-1][1]
    assert e2e.crc_ok(0xA0, out) and e2e.counter_of(out) == 3
    assert bench_db.decode_message(0xA0, out, decode_choices=False)["MotorTorqueReq"] == pytest.approx(3000.0)
    gw.rules.clear()
    gw.add_rule({"kind": "corrupt", "from": "vcu", "ids": [0xA0], "bits": [30], "duration": 5})
    gw.handle("vcu", 0.0, 0xA0, frame, frame, lambda b: b)
    assert sent[-1][1][3] == frame[3] ^ 0x40 and not e2e.crc_ok(0xA0, sent[-1][1])
    gw.rules.clear()
    gw.add_rule({"kind": "drop", "from": "plant", "duration": 5})
    n = len(sent)
    gw.handle("plant", 0.0, 0x120, b"\0" * 8, b"\0" * 8, lambda b: b)
    gw.handle("plant", 0.0, 0xA0, frame, frame, lambda b: b)  # a VCU ID from the plant side: not routed
    assert len(sent) == n and gw.not_routed["plant"] == 1
    with pytest.raises(ValueError):
        gw.add_rule({"kind": "explode"})


def _rule_engine(db):
    from evsil_harness.gateway import Gateway

    gw = Gateway.__new__(Gateway)  # the rule engine alone, no sockets
    gw.db, gw.rules, gw._next_rule, gw.route_all = db, [], 1, True
    gw._events, gw._pending, gw._seq, gw._fv, gw._keys = None, [], 0, {}, None
    gw._last_release = {"vcu": 0.0, "plant": 0.0}
    gw.forwarded = {"vcu": 0, "plant": 0}
    sent = []
    gw._send = lambda dest, item: sent.append((dest, item))
    return gw, sent


@pytest.mark.parametrize("rule, refused", [
    # A fault that could never act must be refused when it is asked for, not pass as done.
    ({"kind": "rewrite", "ids": ["VCU_MotorCmd"], "signal": "MotorTorqueReqq", "value": 3000}, "has no signal"),
    ({"kind": "rewrite", "ids": ["VCU_MotorCmd"], "signal": "MotorTorqueReq", "value": 4000}, "raw bits hold"),
    ({"kind": "rewrite", "ids": ["VCU_MotorCmd"], "signal": "MotorTorqueReq", "value": float("nan")}, "finite"),
    ({"kind": "corrupt", "bits": [100]}, "bit 0..63"),
    ({"kind": "corrupt", "bits": [-1]}, "bit 0..63"),
    ({"kind": "drop", "every": 0}, "every 0"),
    ({"kind": "drop", "every": -2}, "every -2"),
    ({"kind": "drop", "after": -1}, "after -1"),
    ({"kind": "drop", "duration": float("inf")}, "duration inf"),
    ({"kind": "delay", "delay": -0.1}, "delay -0.1"),
])
def test_gateway_rules_that_could_not_act_are_refused(bench_db, rule, refused):
    gw, _ = _rule_engine(bench_db)
    with pytest.raises(ValueError, match=refused):
        gw.add_rule({"duration": 1, **rule})
    assert gw.rules == []


def test_a_rewrite_at_the_edge_of_the_raw_bits_acts_and_a_short_frame_is_counted_not_misflipped(bench_db, capsys):
    gw, sent = _rule_engine(bench_db)
    frame = E2eSender(bench_db, "VCU_MotorCmd", counter=3).payload(MotorMode="DRIVE", MotorTorqueReq=15.0)
    gw.add_rule({"kind": "rewrite", "ids": ["VCU_MotorCmd"], "signal": "MotorTorqueReq", "value": 3276.7,
                 "duration": 5})
    gw.handle("vcu", 0.0, 0xA0, frame, frame, lambda b: b)
    assert bench_db.decode_message(0xA0, sent[-1][1], decode_choices=False)["MotorTorqueReq"] == pytest.approx(3276.7)
    gw.rules.clear()
    # Bit 60 exists in 8 bytes, not in 4: the short frame goes on as it came, counted, said once.
    r = gw.add_rule({"kind": "corrupt", "ids": [0x120], "bits": [60], "duration": 5})
    for _ in range(3):
        gw.handle("plant", 0.0, 0x120, b"\1\2\3\4", b"\1\2\3\4", lambda b: b)
    assert [item for _, item in sent[-3:]] == [b"\1\2\3\4"] * 3
    assert (r.matched, r.acted, r.failed) == (3, 0, 3)
    assert capsys.readouterr().err.count("rule 2 (corrupt)") == 1


def test_spoof_values_are_checked_before_anything_is_sent_and_merge_with_the_defaults(bench_db):
    from evsil_harness import faults

    class NoBus:
        def recv(self, timeout=None):
            raise AssertionError("nothing may be read (or sent) for a refused spoof")

    for kw, refused in [
        ({"message": "NoSuch"}, "no message 'NoSuch'"),
        ({"signals": {"MotorTorq": 250}}, "has no signal 'MotorTorq'"),
        ({"signals": {"MotorMode": "DRIV"}}, "DRIV: not a number nor one of its values"),
        ({"signals": {"MotorTorqueReq": 99999}}, "cannot carry"),
        ({"duration": 0}, "duration 0"),
        ({"count": 0}, "count >= 1"),
    ]:
        with pytest.raises(ValueError, match=refused):
            faults.spoof(NoBus(), bench_db, **kw)
    with pytest.raises(ValueError, match="speed 0"):
        faults.replay(NoBus(), "/nonexistent.log", speed=0)

    # One --set keeps the other default (MotorMode=DRIVE): the docs' example forges DRIVE frames.
    class OneFrame:
        def __init__(self):
            self.sent, self.real = [], [can.Message(arbitration_id=0xA0, is_extended_id=False,
                                                    data=E2eSender(bench_db, "VCU_MotorCmd").payload())]

        def recv(self, timeout=None):
            return self.real.pop() if self.real else None

        def send(self, m):
            self.sent.append(m)

    bus = OneFrame()
    out = faults.spoof(bus, bench_db, signals={"MotorTorqueReq": 100.0}, count=1)
    assert out["sent"] == 1
    decoded = bench_db.decode_message(0xA0, bus.sent[0].data)
    assert str(decoded["MotorMode"]) == "DRIVE" and decoded["MotorTorqueReq"] == pytest.approx(100.0)


def test_scenario_text_from_a_dict():
    t = scenario_text({"duration": 5.0, "cycle": {"step_kmh": 30.0, "duration_s": 10.0}, "vcu": {"regen_enabled": False}})
    assert t.startswith("duration = 5.0\n") and "[cycle]\nstep_kmh = 30.0" in t and "regen_enabled = false" in t


def test_bus_urls_the_harness_opens_and_a_clear_no_for_batched_ones():
    from evsil_harness.udpbus import parse_url

    assert str(parse_url("udp")) == "udp:239.74.163.2:43113"
    assert str(parse_url("udp:239.1.2.3:5000")) == "udp:239.1.2.3:5000"
    assert str(parse_url("socketcan:vcan0")) == "socketcan:vcan0"
    # A batched bus carries several frames per datagram, which python-can cannot read: the
    # message names the per-frame bus to use instead.
    for url, instead in [
        ("udp+batch", "udp"),
        ("udp+batch:239.1.2.3:5000", "udp:239.1.2.3:5000"),
        ("udp+batch:239.1.2.3:5000@10.0.0.1", "udp:239.1.2.3:5000"),  # the harness stays on loopback
    ]:
        with pytest.raises(ValueError, match=f"cannot read a batched bus.*on {instead} "):
            parse_url(url)


def test_the_harness_bus_stamps_messages_in_the_order_sent():
    # evsil's nodes put a tick's frames back into the order their sender stamped them, so a
    # stamp must never go back: not for a message sent on with its receive time, nor when the
    # clock steps. A later stamp of the caller's own (a replayed log) is kept.
    from can.interfaces.udp_multicast.utils import unpack_message

    from evsil_harness.udpbus import EvsilUdpBus

    import threading

    bus = EvsilUdpBus.__new__(EvsilUdpBus)  # no sockets: only send's stamping is under test
    bus._last_stamp = 0.0
    bus._send_lock = threading.Lock()
    sent: list[bytes] = []
    bus.send_raw = sent.append
    fresh = can.Message(arbitration_id=0x0A2, data=bytes(8), is_extended_id=False)
    received = can.Message(timestamp=time.time() - 5.0, arbitration_id=0x0A3, data=bytes(8),
                           is_extended_id=False)
    future = can.Message(timestamp=time.time() + 100.0, arbitration_id=0x0A0, data=bytes(8),
                         is_extended_id=False)
    fd = can.Message(arbitration_id=0x123, data=bytes(12), is_fd=True, bitrate_switch=True,
                     is_extended_id=False)
    nan = can.Message(timestamp=float("nan"), arbitration_id=0x0A1, data=bytes(4), is_extended_id=False)
    for m in (fresh, received, fresh, future, fresh, fresh, fd, nan, fresh):
        EvsilUdpBus.send(bus, m)
    got = [unpack_message(d) for d in sent]
    stamps = [m.timestamp for m in got]
    assert all(b - a >= 0.9e-6 for a, b in zip(stamps, stamps[1:])), stamps
    assert stamps[3] == future.timestamp
    assert [m.arbitration_id for m in got] == [0x0A2, 0x0A3, 0x0A2, 0x0A0, 0x0A2, 0x0A2, 0x123, 0x0A1, 0x0A2]
    assert got[6].is_fd and got[6].bitrate_switch and len(got[6].data) == 12, "a restamped FD frame stays FD"
    assert fresh.timestamp == 0.0 and received.timestamp < stamps[0], "the caller's messages are not changed"


def test_a_program_of_ones_own_gets_every_scenarios_cycle(tmp_path):
    """EVSIL_CYCLE for a cycle scenario (NEDC), not only for a step: the C and Python clients exit
    without it. The table is evsil's own resolution (`evsil cycles --csv`)."""
    import subprocess

    from conftest import ROOT
    from evsil_harness import Bench
    from evsil_harness.paths import binary

    b = Bench(tmp_path, scenario="scenarios/nedc.toml", duration=5.0)
    (tmp_path / "scenario.toml").write_text((ROOT / "scenarios" / "nedc.toml").read_text())
    env = b.node_env("vcu")
    want = subprocess.run([str(binary("evsil")), "cycles", "--csv", "nedc"], capture_output=True, text=True,
                          timeout=60, cwd=ROOT).stdout
    assert want.startswith("time_s,speed_kmh\n0,0\n") and len(want.splitlines()) > 50, want[:200]
    assert open(env["EVSIL_CYCLE"]).read() == want


def test_e2e_predictions_cover_what_one_recorder_cannot_order(bench_db):
    """Two senders' frames microseconds apart may reach the plant in the other order than the recorder's:
    the prediction must hold both readings, and only one when the log is unambiguous."""
    from evsil_harness.reactions import e2e_prediction, e2e_predictions

    t0 = 2000.0
    mcu, cmd = E2eSender(bench_db, "MCU_State"), E2eSender(bench_db, "VCU_MotorCmd")
    ticks = [Record(t0 + 0.01 * k, 0x120, mcu.payload(), bench_db) for k in range(12)]
    real = [Record(t0 + 0.005 + 0.01 * k, 0xA0, cmd.payload(), bench_db) for k in range(11)]
    replay = E2eSender(bench_db, "VCU_MotorCmd", counter=5)

    def log(gap):
        spoof = Record(real[4].t + gap, 0xA0, replay.payload(counter=5), bench_db)
        return Log(sorted(ticks + real + [spoof], key=lambda r: r.t))

    far = log(0.002)
    p = e2e_predictions(far, "VCU_MotorCmd")
    assert p.ambiguous == 0 and p.possible == {tuple(sorted(p.counts.items()))}
    assert p.counts == e2e_prediction(far, "VCU_MotorCmd")
    near = log(0.00005)
    swapped = Log(sorted(near.records, key=lambda r: (r.t if r.data != real[4].data else r.t + 0.0001)))
    a, b = e2e_prediction(near, "VCU_MotorCmd"), e2e_prediction(swapped, "VCU_MotorCmd")
    assert a != b, (a, b)  # the order matters here: the test would not test anything otherwise
    p = e2e_predictions(near, "VCU_MotorCmd")
    assert p.ambiguous == 1 and p.counts == a
    assert p.allows(**a) and p.allows(**b) and len(p.possible) == 2
    assert not p.allows(WRONG_SEQUENCE=a["WRONG_SEQUENCE"] + 5)
    assert p.nearest(("REPEATED", "WRONG_SEQUENCE"), 1000) == max(x["REPEATED"] + x["WRONG_SEQUENCE"] for x in (a, b))
