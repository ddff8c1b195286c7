"""The gateway's rules and the scripts that add them, without a bench run (frames made here):

* a delay holds only the IDs it selects, order kept per ID, and is bounded (0 < delay <= 10 s);
* ``every`` counts per ID;
* a rewrite of an authenticated command loads its keys when the rule is added (never per frame), from
  the key file the client names (range.py: its own --secoc-keys / $EVSIL_SECOC_KEYS, not the gateway's
  environment), refuses keys the frames do not verify under, and counts a frame it cannot re-sign as failed;
* a ``--wait`` script stopped by SIGINT / SIGTERM / SIGHUP clears its rule; ``clear`` ends rules by hand.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import uuid

import can
import pytest

from conftest import ROOT, in_private_netns, wait_until
from evsil_harness import e2e, secoc
from evsil_harness.gateway import Gateway, GatewayClient
from evsil_harness.udpbus import open_bus

FAULTS = ROOT / "scripts" / "faults"
MCU_STATE, BMS_STATE, ESC_STATE, MOTOR_CMD = 0x120, 0x130, 0x140, 0x0A0
SECRET_KEYS = {0x0A0: bytes(range(0xC0, 0xD0)), 0x0A1: bytes(range(0xD0, 0xE0)), 0x0A2: bytes(range(0xE0, 0xF0))}

pytestmark = pytest.mark.skipif(not in_private_netns(), reason="the gateway joins UDP groups: run in scripts/netns-run")

_ports = iter(range(32_000 + os.getpid() % 5_000 * 2, 65_000, 2))


def bus_urls() -> tuple[str, str]:
    port = next(_ports)
    return f"udp:239.74.163.71:{port}", f"udp:239.74.163.72:{port + 1}"


@pytest.fixture
def gw(dbc):
    """A gateway in this process whose sends are recorded (``gw.sent``: (dest, payload, monotonic time))."""
    vcu, plant = bus_urls()
    g = Gateway(vcu, plant, control=f"evsil-gw-t-{uuid.uuid4().hex[:8]}", db=dbc)
    g.sent = []
    g._send = lambda dest, item: g.sent.append((dest, item, time.monotonic()))
    try:
        yield g
    finally:
        g.close()


def feed(g: Gateway, side: str, can_id: int, data: bytes) -> None:
    g.handle(side, time.time(), can_id, data, data, lambda new: new)


def sent_ids(g: Gateway) -> list[bytes]:
    return [item for _, item, _ in g.sent]


@pytest.fixture
def key_file(tmp_path):
    f = tmp_path / "keys.txt"
    secoc.write_keys(f, SECRET_KEYS)
    return f


class MotorCmds:
    """Authenticated VCU_MotorCmd payloads as the VCU sends them (counter, FV 1, 2, ...)."""

    def __init__(self, db, keys):
        self.tx = e2e.E2eSender(db, "VCU_MotorCmd", strict=False)
        self.auth = secoc.Authenticator(keys)

    def next(self, torque: float = 15.0) -> bytes:
        return self.auth.authenticate(MOTOR_CMD, self.tx.payload(MotorMode="DRIVE", MotorTorqueReq=torque))


def verifies(data: bytes, keys, fv: int) -> bool:
    return secoc.mac(keys[MOTOR_CMD], MOTOR_CMD, data, fv) == data[5:8] and data[4] == fv & 0xFF


# -- delay ---------------------------------------------------------------------------------------------
def test_a_delay_holds_only_the_ids_it_selects(gw):
    gw.add_rule({"kind": "delay", "from": "plant", "ids": ["MCU_State"], "duration": 5, "delay": 0.2})
    mcu, esc = bytes([1] * 8), bytes([2] * 6)
    feed(gw, "plant", MCU_STATE, mcu)
    feed(gw, "plant", ESC_STATE, esc)
    # ESC_State is not delayed: forwarded at once (it was held behind the MCU_State).
    assert sent_ids(gw) == [esc]
    time.sleep(0.25)
    gw._release_due()
    assert sent_ids(gw) == [esc, mcu]
    assert gw.stats()["pending"] == 0


def test_a_delay_keeps_the_order_of_its_ids(gw):
    # A held MCU_State, then the rule ends: the next one is not delayed but must not overtake it.
    rule = gw.add_rule({"kind": "delay", "from": "plant", "ids": ["MCU_State"], "duration": 5, "delay": 0.2})
    a, b, c = (bytes([i] * 8) for i in (1, 2, 3))
    feed(gw, "plant", MCU_STATE, a)
    gw.clear(rule.id)
    feed(gw, "plant", MCU_STATE, b)
    assert sent_ids(gw) == []
    time.sleep(0.25)
    gw._release_due()
    assert sent_ids(gw) == [a, b]
    feed(gw, "plant", MCU_STATE, c)  # nothing held before it: at once
    assert sent_ids(gw) == [a, b, c]


def test_a_delay_of_every_nth_frame_is_refused(gw):
    """Order is kept per ID, so the frames between held ones queued behind them: `delay.py --every 2`
    delayed every frame while its events listed half. Refused, by the gateway and by delay.py (exit 2)."""
    with pytest.raises(ValueError, match="a delay holds every frame of its IDs, so every must be 1"):
        gw.add_rule({"kind": "delay", "ids": ["MCU_State"], "duration": 5, "delay": 0.2, "every": 2})
    assert gw.rules == []
    r = subprocess.run([sys.executable, str(FAULTS / "delay.py"), "--control", "evsil-gw-none", "--delay", "0.04",
                        "--every", "2"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--every 2: a delay holds every frame" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and "no gateway answers" not in r.stderr, r.stderr


@pytest.mark.parametrize("delay", [0, -0.1, float("nan"), float("inf"), 10.5])
def test_a_delay_outside_0_to_10_s_is_refused(gw, delay):
    with pytest.raises(ValueError, match="delay .*at most 10"):
        gw.add_rule({"kind": "delay", "duration": 1, "delay": delay})


@pytest.mark.parametrize("delay", ["0", "-1", "nan", "inf", "11"])
def test_delay_py_refuses_a_bad_delay(delay):
    r = subprocess.run([sys.executable, str(FAULTS / "delay.py"), "--control", "evsil-gw-none", "--delay", delay],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--delay" in r.stderr and "at most 10" in r.stderr, r.stderr


# -- every ---------------------------------------------------------------------------------------------
def test_every_counts_per_id(gw):
    r = gw.add_rule({"kind": "corrupt", "from": "plant", "ids": ["MCU_State", "BMS_State"], "duration": 5,
                     "every": 2, "bits": [63]})
    for _ in range(3):
        feed(gw, "plant", MCU_STATE, bytes(8))
        feed(gw, "plant", BMS_STATE, bytes(8))
    out = sent_ids(gw)
    changed = [i for i, d in enumerate(out) if d != bytes(8)]
    # The 1st and 3rd of each ID (counted across IDs, every BMS_State was the 2nd: never corrupted).
    assert changed == [0, 1, 4, 5], changed
    assert r.matched == 6 and r.acted == 4


# -- rewrite and SecOC keys ----------------------------------------------------------------------------
def test_rewrite_keys_are_loaded_when_the_rule_is_added_not_per_frame(gw, dbc, key_file, monkeypatch):
    calls = []
    real = secoc.load_keys
    monkeypatch.setattr(secoc, "load_keys", lambda *a, **k: calls.append(a) or real(*a, **k))
    cmds = MotorCmds(dbc, SECRET_KEYS)
    r = gw.add_rule({"kind": "rewrite", "ids": [MOTOR_CMD], "signal": "MotorTorqueReq", "value": 3000.0,
                     "duration": 5, "secoc_keys": str(key_file)})
    assert len(calls) == 1 and r.keys == f"key file {key_file}"
    for fv in range(1, 6):
        feed(gw, "vcu", MOTOR_CMD, cmds.next())
        out = gw.sent[-1][1]
        assert verifies(out, SECRET_KEYS, fv) and e2e.crc_ok(MOTOR_CMD, out)
        assert dbc.get_message_by_frame_id(MOTOR_CMD).decode(out)["MotorTorqueReq"] == pytest.approx(3000.0)
    assert len(calls) == 1, "keys loaded in the forwarding path"
    assert r.acted == 5 and r.failed == 0


def test_keys_the_frames_do_not_verify_under_are_refused_when_the_rule_is_added(gw, dbc, key_file):
    cmds = MotorCmds(dbc, SECRET_KEYS)
    feed(gw, "vcu", MOTOR_CMD, cmds.next())  # the run's frames, on a key file
    rule = {"kind": "rewrite", "ids": [MOTOR_CMD], "signal": "MotorTorqueReq", "value": 3000.0, "duration": 5}
    with pytest.raises(ValueError, match="does not verify under the INSECURE default keys"):
        gw.add_rule({**rule, "secoc_keys": None})
    assert gw.add_rule({**rule, "secoc_keys": str(key_file)}).keys == f"key file {key_file}"
    # A request that names no keys: the gateway's own (here the default), not checked against the frames.
    assert gw.add_rule(rule).keys == "the gateway's: the INSECURE default keys"


def test_a_frame_that_cannot_be_re_signed_is_counted_as_failed(gw, dbc):
    r = gw.add_rule({"kind": "rewrite", "ids": [MOTOR_CMD], "signal": "MotorTorqueReq", "value": 3000.0,
                     "duration": 5, "secoc_keys": None})  # before any frame: nothing to check the keys against
    cmds = MotorCmds(dbc, SECRET_KEYS)
    frames = [cmds.next() for _ in range(3)]
    for f in frames:
        feed(gw, "vcu", MOTOR_CMD, f)
    assert sent_ids(gw) == frames, "frames the gateway cannot re-sign are forwarded as they came"
    assert r.acted == 0 and r.failed == 3 and "does not verify" in r.why
    assert r.summary()["why"] == r.why and "keys" in r.summary()


def test_key_file_errors_go_to_the_client_without_key_material(gw, tmp_path):
    bad = tmp_path / "bad.txt"
    bad.write_text("00112233445566778899aabbccddeeff = VCU_MotorCmd\n")
    rule = {"kind": "rewrite", "ids": [MOTOR_CMD], "signal": "MotorTorqueReq", "value": 3000.0, "duration": 5}
    for path, said in ((bad, "not shown"), (tmp_path / "missing.txt", "cannot read")):
        with pytest.raises(ValueError) as e:
            gw.add_rule({**rule, "secoc_keys": str(path)})
        assert said in str(e.value) and str(path) in str(e.value) and "00112233" not in str(e.value)
    assert gw.rules == []


def forged(db, real: bytes, fv_byte: int) -> bytes:
    """A spoofed VCU_MotorCmd after ``real``: its counter + 1, correct CRC, high torque, the freshness byte
    ``fv_byte`` and a MAC made up without the key."""
    tx = e2e.E2eSender(db, "VCU_MotorCmd", strict=False)
    return tx.payload(counter=e2e.next_counter(e2e.counter_of(real)), MotorMode="DRIVE", MotorTorqueReq=250.0,
                      VCU_MotorCmd_Freshness=fv_byte, VCU_MotorCmd_Mac=0x123456)


@pytest.mark.parametrize("nodes_keys", ["default", "key file"])
@pytest.mark.parametrize("restart", [False, True])
def test_flood_spoof_and_replay_frames_do_not_move_the_freshness_a_rewrite_signs_with(gw, dbc, key_file, nodes_keys,
                                                                                     restart):
    """The gateway follows the freshness value only from the sender's frames: after junk, forged and replayed
    VCU_MotorCmd (as the Rust receiver ignores them), range.py with the nodes' keys is accepted and its
    rewrites verify; before, one such frame moved it for good and every later rule was refused."""
    keys = secoc.default_keys() if nodes_keys == "default" else SECRET_KEYS  # the gateway's own: the default
    cmds = MotorCmds(dbc, keys)
    real = [cmds.next() for _ in range(40)]
    for f in real[:30]:
        feed(gw, "vcu", MOTOR_CMD, f)
    last = real[29]
    junk = [e2e.with_wrong_crc(MOTOR_CMD, bytes([0, 1, 2, 3, 0x00, 9, 9, 9])),   # flood: CRC wrong
            forged(dbc, last, 0x00),                                           # spoof, FV byte 0: next epoch
            forged(dbc, last, 0xF0),                                           # spoof, far ahead
            real[3],                                                           # replay of an authentic frame
            e2e.E2eSender(dbc, "VCU_MotorCmd", strict=False).payload(          # no authenticator
                counter=e2e.next_counter(e2e.counter_of(last)), MotorMode="DRIVE", MotorTorqueReq=250.0)]
    for f in junk:
        feed(gw, "vcu", MOTOR_CMD, f)
    if restart:  # the VCU killed and started again: its FV counts from 1, after a silence
        time.sleep(0.05)
        cmds = MotorCmds(dbc, keys)
        real = [cmds.next() for _ in range(10)]
        first = 0
    else:
        first = 30
    for f in real[first:first + 5]:
        feed(gw, "vcu", MOTOR_CMD, f)
    if nodes_keys == "default":
        # The keys are known (the gateway's own verify): a forged frame even with the next FV is not the sender's.
        feed(gw, "vcu", MOTOR_CMD, forged(dbc, real[first + 4], (secoc.reconstruct(0, real[first + 4][4]) + 1) & 0xFF))
    rule = {"kind": "rewrite", "ids": [MOTOR_CMD], "signal": "MotorTorqueReq", "value": 3000.0, "duration": 5,
            "secoc_keys": None if nodes_keys == "default" else str(key_file)}
    r = gw.add_rule(rule)  # refused before: "does not verify ... lost count of the freshness value"
    n = len(gw.sent)
    for f in real[first + 5:first + 10]:
        feed(gw, "vcu", MOTOR_CMD, f)
    out = [item for _, item, _ in gw.sent[n:]]
    fv0 = (1 if restart else 31) + 5
    assert r.acted == 5 and r.failed == 0, (r.acted, r.failed, r.why)
    assert all(verifies(o, keys, fv0 + i) for i, o in enumerate(out)), "a rewritten frame does not verify"


# -- the scripts against a gateway process ---------------------------------------------------------------
@pytest.fixture
def gateway_proc(tmp_path):
    """A gateway process (environment without $EVSIL_SECOC_KEYS): (control, vcu url, plant url)."""
    control = f"evsil-gw-t-{uuid.uuid4().hex[:8]}"
    vcu, plant = bus_urls()
    env = {k: v for k, v in os.environ.items() if k != secoc.KEYS_ENV}
    p = subprocess.Popen([sys.executable, str(FAULTS / "gateway.py"), "--control", control, "--vcu-bus", vcu,
                          "--plant-bus", plant], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    try:
        line = p.stdout.readline()
        assert "gateway: ready" in line, line
        yield control, vcu, plant
    finally:
        p.terminate()
        p.wait(timeout=10)


def script(name, *args, env=None, timeout=60):
    return subprocess.run([sys.executable, str(FAULTS / f"{name}.py"), *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, stdin=subprocess.DEVNULL, env=env)


class Sender(threading.Thread):
    """Authenticated VCU_MotorCmd on the VCU's bus every 10 ms; what reaches the plant's bus is kept."""

    def __init__(self, db, keys, vcu, plant):
        super().__init__(daemon=True)
        self.cmds, self.tx, self.rx = MotorCmds(db, keys), open_bus(vcu), open_bus(plant)
        self.got: list[bytes] = []
        self.stop = threading.Event()

    def run(self):
        while not self.stop.is_set():
            self.tx.send(can.Message(arbitration_id=MOTOR_CMD, is_extended_id=False, data=self.cmds.next()))
            end = time.monotonic() + 0.01
            while (left := end - time.monotonic()) > 0:
                m = self.rx.recv(timeout=left)
                if m is not None and m.arbitration_id == MOTOR_CMD:
                    self.got.append(bytes(m.data))

    def close(self):
        self.stop.set()
        self.join(5)
        self.tx.shutdown()
        self.rx.shutdown()


def test_range_re_signs_with_its_own_keys_not_the_gateways(gateway_proc, dbc, key_file):
    control, vcu, plant = gateway_proc
    s = Sender(dbc, SECRET_KEYS, vcu, plant)
    s.start()
    try:
        assert wait_until(lambda: len(s.got) >= 5, timeout=5), "the gateway forwards nothing"
        # The script's environment names the key file: the gateway (whose environment has none) uses it.
        env = dict(os.environ, **{secoc.KEYS_ENV: str(key_file)})
        r = script("range", "--control", control, "--duration", "0.3", "--wait", env=env)
        assert r.returncode == 0, r.stderr
        d = json.loads(r.stdout.splitlines()[-1])
        assert d["acted"] >= 10 and d["failed"] == 0 and d["keys"] == f"key file {key_file}", d
        # Without it, the INSECURE default keys: refused at once, the frames do not verify under them.
        env = {k: v for k, v in os.environ.items() if k != secoc.KEYS_ENV}
        r = script("range", "--control", control, "--duration", "0.3", "--wait", env=env)
        assert r.returncode == 1 and "does not verify under the INSECURE default keys" in r.stderr, r.stderr
        assert SECRET_KEYS[MOTOR_CMD].hex() not in r.stderr + r.stdout
    finally:
        s.close()
    rewritten = [f for f in s.got if dbc.get_message_by_frame_id(MOTOR_CMD).decode(f)["MotorTorqueReq"] > 2999]
    assert len(rewritten) >= 10
    last = secoc.Verifier(SECRET_KEYS[MOTOR_CMD], MOTOR_CMD, window=1 << 30)
    assert all(last.verify(f) for f in rewritten), "a rewritten frame's MAC does not verify under the nodes' keys"


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP])
def test_a_wait_script_stopped_by_a_signal_clears_its_rule(gateway_proc, sig):
    control = gateway_proc[0]
    gw = GatewayClient(control)
    p = subprocess.Popen([sys.executable, str(FAULTS / "drop.py"), "--control", control, "--from", "plant",
                          "--duration", "30", "--wait"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_until(lambda: any(r["active"] for r in gw.stats()["rules"]), timeout=10)
        time.sleep(0.1)  # the script is in its wait
        p.send_signal(sig)
        out, err = p.communicate(timeout=10)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 128 + sig, err
    rule = json.loads(out.splitlines()[-1])
    assert rule["interrupted"] == signal.Signals(sig).name and not rule["active"], rule
    assert not any(r["active"] for r in gw.stats()["rules"]), "the rule outlived its script"


def test_a_wait_script_that_fails_mid_wait_clears_its_rule(gateway_proc, monkeypatch, capsys):
    from evsil_harness import faults

    control = gateway_proc[0]
    gw = GatewayClient(control)

    def sleep(s):  # what time.sleep(1e10) does: the wait fails once the rule is in force
        raise OverflowError("timestamp too large to convert to C _PyTime_t")

    monkeypatch.setattr(faults.time, "sleep", sleep)
    with pytest.raises(OverflowError):
        faults.main_drop(["--control", control, "--from", "plant", "--duration", "30", "--wait"])
    monkeypatch.undo()
    assert gw.stats()["rules"], "no rule was added: nothing tested"
    assert not any(r["active"] for r in gw.stats()["rules"]), "the rule outlived the script that failed"
    assert "cleared" in capsys.readouterr().err


def test_clear_ends_a_rule_by_hand(gateway_proc):
    control = gateway_proc[0]
    gw = GatewayClient(control)
    rule = json.loads(script("drop", "--control", control, "--duration", "30").stdout)["rule"]
    other = json.loads(script("drop", "--control", control, "--duration", "30").stdout)["rule"]
    r = script("clear", "--control", control, "--rule", rule)
    assert r.returncode == 0 and json.loads(r.stdout)["cleared"] == [rule], r.stderr
    assert [x["id"] for x in gw.stats()["rules"] if x["active"]] == [other]
    r = script("clear", "--control", control, "--rule", 999)
    assert r.returncode == 1 and "no rule 999" in r.stderr, r.stderr
    # The documented form in a checkout: python -m evsil_harness with PYTHONPATH=harness.
    r = subprocess.run([sys.executable, "-m", "evsil_harness", "clear", "--control", control], cwd=ROOT,
                       env=dict(os.environ, PYTHONPATH="harness"), capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and json.loads(r.stdout)["cleared"] == [other], r.stderr
    assert not any(x["active"] for x in gw.stats()["rules"])
