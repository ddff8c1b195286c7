"""``evsil run`` over real SocketCAN: real time on vcan0 (recorded by candump too), lockstep vs UDP.

Requirements:
- ``evsil run accel-50 --realtime --bus socketcan:vcan0`` completes, exits 0, meets its target
  (0-50 km/h in 3.1 +/- 0.2 s) and its log holds every frame the nodes sent;
- ``candump -L vcan0`` records the same run: the same frames as evsil's recorder, with the same
  kernel receive times, and ``evsil replay ecu`` accepts that log and replays it;
- a lockstep run over socketcan:vcan0 gives the same frame sequence as over the UDP bus, and
  the VCU's kernel filter keeps the recorder's flow control (which only the plant reads) out
  of its process, where UDP has to drop it in user space.
"""

from __future__ import annotations

import re

import pytest

import vmlib
from vmlib import Candump, figure, load_json, read_lines, run

#: The requirement of accel-50 (its [pass] criterion t_0_50_s and the prototype's 3.1 s).
T_0_50_S = (2.9, 3.3)
#: Real-time attempts before the requirement is reported as not verifiable on this platform.
ATTEMPTS = 3
#: The recorder's flow control in lockstep (run/src/record/mod.rs: WINDOW, ACK_STRIDE).
RECORDER_WINDOW, RECORDER_ACK_STRIDE = 16, 4
LOCKSTEP_SCENARIO = vmlib.ROOT / "tests" / "vm" / "scenarios" / "lockstep-accel-20s.toml"


class Attempt:
    """One ``evsil run accel-50 --realtime`` with candump recording alongside."""

    def __init__(self, evsil, workdir):
        self.dir = workdir
        self.run_dir = workdir / "run"
        cd = Candump(vmlib.VCU_IFACE, workdir / "candump.log")
        try:
            self.done = run([evsil, "run", "accel-50", "--realtime", "--bus", f"socketcan:{vmlib.VCU_IFACE}",
                             "--out", self.run_dir, "-q"], workdir, "evsil-run", timeout=120)
        finally:
            cd.stop()
        self.summary = load_json(self.run_dir / "summary.json")
        self.reports = {n: load_json(self.run_dir / f"{n}.json") for n in ("plant", "vcu")}
        self.stalls = vmlib.realtime_stalls(self.summary, self.reports)

    def meets_target(self) -> bool:
        t = self.summary.get("t_0_50_s")
        return self.done.returncode == 0 and t is not None and T_0_50_S[0] <= t <= T_0_50_S[1]


@pytest.fixture(scope="module")
def realtime(evsil, tmp_path_factory):
    """Up to ATTEMPTS runs; the first on which the bench kept real time is judged (all are returned)."""
    attempts = []
    for n in range(1, ATTEMPTS + 1):
        a = Attempt(evsil, tmp_path_factory.mktemp(f"realtime-{n}", numbered=False))
        attempts.append(a)
        s = a.summary
        figure("realtime accel-50", f"attempt {n}", f"t_0_50 {s.get('t_0_50_s')} s, exit {a.done.returncode}, "
               f"deadline misses plant/vcu {a.reports['plant'].get('deadline_misses')}/"
               f"{a.reports['vcu'].get('deadline_misses')}, ticks missing {s.get('ticks_missing')}, "
               f"unanswered {s.get('ticks_unanswered')}, tick lateness p99 plant "
               f"{(a.reports['plant'].get('tick_lateness_us') or {}).get('p99')} us")
        if not a.stalls or a.meets_target():
            break
        print(f"attempt {n}: missed the target with a platform stall, repeating: {'; '.join(a.stalls)}")
    return attempts


def test_realtime_run_over_socketcan_completes_with_every_frame_logged(realtime):
    for a in realtime:
        assert a.done.returncode in (0, 1), a.done.stderr[-2000:]
        s = a.summary
        assert s["mode"] == "realtime" and s["bus"].startswith("socketcan:vcan0"), (s["mode"], s["bus"])
        assert s["scenario_completed"], f"{a.run_dir}: the scenario did not complete: {s.get('notes')}"
        assert s["log_complete"], f"{a.run_dir}: bus.log lacks frames the nodes sent: {s['frames_logged']}"
        for node in ("plant", "vcu"):
            sent = a.reports[node]["frames_sent"]
            assert s["frames_logged"][node] == sent == s["frames_sent"][node], (node, s["frames_logged"], sent)
        # The plant ends the scenario; the VCU runs until told to stop, like an ECU.
        assert a.reports["plant"]["exit_reason"] == "scenario end", a.reports["plant"]["exit_reason"]
        assert s["frames_logged"]["other"] == 0 and s["frames_undecodable"] == 0 and s["frames_e2e_invalid"] == 0


def test_realtime_run_over_socketcan_meets_its_target(realtime):
    a = realtime[-1]
    s = a.summary
    figure("realtime accel-50", "t_0_50", s["t_0_50_s"], "s", f"{T_0_50_S[0]} .. {T_0_50_S[1]}")
    # A stall can only excuse a miss: a run that meets the target verifies it, stalls or not.
    if a.stalls and not a.meets_target():
        vmlib.not_verified(f"evsil run accel-50 --realtime: t_0_50 = {s['t_0_50_s']} s (exit {a.done.returncode})",
                           [f"attempt {i + 1}: {'; '.join(x.stalls)}" for i, x in enumerate(realtime)])
    # The bench kept real time: the requirement holds, exactly as on a host.
    assert s["t_0_50_s"] is not None and T_0_50_S[0] <= s["t_0_50_s"] <= T_0_50_S[1], s["criteria"]
    assert a.done.returncode == 0, f"evsil run failed its criteria: {s['criteria']}\n{a.done.stderr[-1500:]}"


def test_candump_records_the_same_frames_with_the_same_kernel_times(realtime):
    """candump and evsil's recorder are two sockets on vcan0: each frame, its data and its kernel
    receive time are the same in both logs. Across senders the order may differ (vcan delivers
    on the sending CPU: two nodes sending at the same moment from two CPUs reach two sockets in
    either order), so frames are compared per ID, in order."""
    for a in realtime:
        ours = read_lines(a.run_dir / "bus.log")
        theirs = read_lines(a.dir / "candump.log")
        assert {ln.iface for ln in theirs} == {vmlib.VCU_IFACE}
        assert len(theirs) == len(ours), (f"candump recorded {len(theirs)} frames, evsil's recorder {len(ours)} "
                                          f"(a socket buffer overflowed?)")
        mine, cands = vmlib.by_id(ours), vmlib.by_id(theirs)
        assert sorted(mine) == sorted(cands)
        worst = 0.0
        for can_id, seq in mine.items():
            other = cands[can_id]
            assert [x.frame for x in seq] == [x.frame for x in other], (
                f"{can_id}: {vmlib.first_difference([x.frame for x in seq], [x.frame for x in other])}")
            worst = max(worst, max(abs(x.t - y.t) for x, y in zip(seq, other)))
        # candump truncates the kernel's nanoseconds to microseconds (SO_TIMESTAMP), evsil rounds them.
        assert worst <= 1.5e-6, f"receive times differ by up to {worst * 1e6:.1f} us: not the same kernel stamp"
        reordered = sum(x != y for x, y in zip(vmlib.frames(ours), vmlib.frames(theirs)))
        figure("candump vs evsil recorder", f"{a.dir.name}: frames at another position across senders",
               reordered, f"of {len(ours)}")


def _replay(evsil, log, run_dir, workdir, name):
    d = run([evsil, "replay", "ecu", log, "--scenario", run_dir / "scenario.toml", "--report",
             workdir / f"{name}.md"], workdir, name, timeout=120)
    text = d.stderr + d.stdout
    assert d.returncode in (0, 1), f"evsil replay ecu {log} refused it ({d.returncode}):\n{text[-2000:]}"
    return d, text


def test_replay_ecu_accepts_the_candump_log(evsil, realtime):
    a = realtime[-1]
    d, text = _replay(evsil, a.dir / "candump.log", a.run_dir, a.dir, "replay-candump")
    m = re.search(r"log\s+(\d+) lines, (\d+) frames.*?set aside: (\d+) handshake, (\d+) recorder acks, "
                  r"(\d+) unknown IDs, (\d+) error frames", text)
    assert m, text[-2000:]
    lines, nframes, *aside = map(int, m.groups())
    assert lines == nframes == a.summary["frames_total"], (lines, nframes, a.summary["frames_total"])
    assert aside == [0, 0, 0, 0], aside
    verdict = re.search(r"result\s+(.*)", text)
    figure("replay ecu of candump -L", "verdict", verdict.group(1) if verdict else "?")
    # The same verdict as a replay of evsil's own log of the run.
    d2, text2 = _replay(evsil, a.run_dir / "bus.log", a.run_dir, a.dir, "replay-buslog")
    verdict2 = re.search(r"result\s+(.*)", text2)
    figure("replay ecu of evsil's bus.log", "verdict", verdict2.group(1) if verdict2 else "?")
    if a.stalls:
        # The platform did not keep real time: the VCU ran before frames arrived, and candump's
        # socket and the recorder's got some frames in another order (docs/replay.md, receive
        # order), so the two logs of the run may cut into ticks differently. Reported, not judged.
        figure("replay ecu", "verdicts after a platform stall (candump / evsil)",
               f"{verdict and verdict.group(1)} / {verdict2 and verdict2.group(1)}", "", "; ".join(a.stalls))
        return
    assert (d.returncode, verdict and verdict.group(1)) == (d2.returncode, verdict2 and verdict2.group(1)), (
        f"candump's log replays differently from evsil's log of the same run:\n{text[-1500:]}\n{text2[-1500:]}")
    assert d.returncode == 0 and "MATCH" in text, f"a run that kept real time does not replay:\n{text[-2500:]}"


@pytest.fixture(scope="module")
def lockstep(evsil, tmp_path_factory):
    out = {}
    for name, bus in (("socketcan", f"socketcan:{vmlib.VCU_IFACE}"), ("udp", "udp")):
        w = tmp_path_factory.mktemp(f"lockstep-{name}", numbered=False)
        d = run([evsil, "run", LOCKSTEP_SCENARIO, "--bus", bus, "--out", w / "run", "-q"], w, "evsil-run",
                timeout=240)
        out[name] = {"done": d, "dir": w / "run", "summary": load_json(w / "run" / "summary.json"),
                     "vcu": load_json(w / "run" / "vcu.json"), "plant": load_json(w / "run" / "plant.json")}
        figure("lockstep", f"{name} run", round(d.seconds, 1), "s",
               f"{out[name]['summary']['ticks']} ticks, {out[name]['summary']['frames_total']} frames")
    return out


def test_lockstep_over_socketcan_passes(lockstep):
    for name, r in lockstep.items():
        r["done"].check(0)
        assert r["summary"]["mode"] == "lockstep" and r["summary"]["log_complete"], (name, r["summary"]["criteria"])


def test_lockstep_over_socketcan_gives_the_frame_sequence_of_udp(lockstep):
    """The same frame sequence over SocketCAN and UDP (the VCU's start-up announcements aside,
    whose number depends on how long start-up takes): every sender's frames, and the whole log.

    The recorder's sockets receive across senders in an order that is not always the causal one
    (a frame is delivered to each socket in turn on the sending CPU, and a receiver woken by an
    early delivery can answer, on another CPU, before a later socket got the question; under
    emulation this shows), and even one sender's frames can overtake each other (one waits in the
    other CPU's backlog). In lockstep the recorder writes tick by tick (the plant's part, then the
    VCU's, each completed with the frames its marker announces and, over UDP, in the order its
    sender stamped them: node/src/protocol/order.rs), so the logs must be identical frame for frame.
    """
    senders = vmlib.dbc_senders()
    logs = {n: read_lines(lockstep[n]["dir"] / "bus.log") for n in ("socketcan", "udp")}
    seqs = {n: vmlib.per_sender(lines, senders) for n, lines in logs.items()}
    assert sorted(seqs["socketcan"]) == sorted(seqs["udp"]) == ["plant", "recorder", "vcu"], list(seqs["socketcan"])
    for who, least in (("plant", 12_000), ("vcu", 8_000), ("recorder", 500)):
        a, b = seqs["socketcan"][who], seqs["udp"][who]
        assert len(a) >= least, (who, len(a))
        assert a == b, f"{who}'s frames differ: {vmlib.first_difference(a, b)}"
    whole = {n: vmlib.frames(lines, skip_handshake=True) for n, lines in logs.items()}
    assert len(whole["socketcan"]) == len(whole["udp"]) > 20_000
    for n, lines in logs.items():
        rec = lockstep[n]["summary"]["recorder"]
        figure("lockstep", f"{n}: tick parts the recorder put back in sent order", rec["reordered_parts"])
        assert rec["lost_markers"] == 0, (n, rec)
        figure("lockstep", f"{n}: VCU answers logged before their SIL_Tick", vmlib.answers_before_cause(lines))
        assert vmlib.answers_before_cause(lines) == 0, f"{n}: the log is not in tick order"
    assert whole["socketcan"] == whole["udp"], vmlib.first_difference(whole["socketcan"], whole["udp"])


def test_vcu_kernel_filter_keeps_the_recorder_acks_out(lockstep):
    """The VCU does not read SIL_RecorderAck (only the plant does): on SocketCAN the kernel never
    delivers it (CAN_RAW_FILTER), on UDP the VCU's process receives it and drops it itself."""
    acks = sum(1 for f in vmlib.frames(read_lines(lockstep["udp"]["dir"] / "bus.log")) if f.startswith("702#"))
    assert acks >= 500, acks
    can_vcu, udp_vcu = lockstep["socketcan"]["vcu"]["bus_stats"], lockstep["udp"]["vcu"]["bus_stats"]
    # Acks sent after the VCU closed its socket (it exits on the last tick) never reach it: the
    # recorder may be up to its window behind the plant (run/src/record: WINDOW 16 ticks, an ack
    # every ACK_STRIDE 4), so the acks of the last 16 ticks plus the one of the last tick. The CI
    # VM's recorder once lagged 3 of them behind.
    late = RECORDER_WINDOW // RECORDER_ACK_STRIDE + 1
    assert acks - late <= udp_vcu["filtered"] <= acks, (udp_vcu, acks, f"at most {late} acks after the VCU's exit")
    assert can_vcu["filtered"] == 0, can_vcu
    assert can_vcu["received"] == udp_vcu["received"], (can_vcu, udp_vcu)
    for name in ("socketcan", "udp"):
        assert lockstep[name]["plant"]["bus_stats"]["filtered"] == 0, lockstep[name]["plant"]["bus_stats"]
    figure("lockstep", "VCU frames filtered in user space (UDP / SocketCAN)",
           f"{udp_vcu['filtered']} / {can_vcu['filtered']}")
