"""The fault scripts as a user types them, against a gateway with no run behind it: a fault that could
never act is refused with a message (exit 1, no traceback), and one that acted on no frame says so under
``--wait`` instead of passing for a fault that happened."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import uuid

import pytest

from conftest import ROOT, in_private_netns
from evsil_harness.gateway import GatewayClient

FAULTS = ROOT / "scripts" / "faults"

pytestmark = pytest.mark.skipif(not in_private_netns(), reason="the gateway joins UDP groups: run in scripts/netns-run")


@pytest.fixture(scope="module")
def gateway():
    control = f"evsil-gw-cli-{uuid.uuid4().hex[:8]}"
    port = 30_000 + os.getpid() % 10_000
    p = subprocess.Popen([sys.executable, str(FAULTS / "gateway.py"), "--control", control,
                          "--vcu-bus", f"udp:239.74.163.61:{port}", "--plant-bus", f"udp:239.74.163.62:{port + 1}"],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        line = p.stdout.readline()
        assert "gateway: ready" in line, line
        yield control
    finally:
        p.terminate()
        p.wait(timeout=10)


def script(name, *args):
    return subprocess.run([sys.executable, str(FAULTS / f"{name}.py"), *map(str, args)], capture_output=True,
                          text=True, timeout=60, stdin=subprocess.DEVNULL)


@pytest.mark.parametrize("name, args, said", [
    ("range", ["--signal", "MotorTorqueReqq"], "VCU_MotorCmd has no signal 'MotorTorqueReqq'"),
    ("range", ["--value", "4000"], "raw bits hold -3276.8 .. 3276.7"),
    ("corrupt", ["--bit", "100"], "each a payload bit 0..63"),
    ("drop", ["--every", "0"], "every 0"),
    # Signals the gateway sets again after the rewrite: the value would never reach the bus.
    ("range", ["--signal", "VCU_MotorCmd_Mac", "--value", "5"], "VCU_MotorCmd_Mac: refused: the SecOC authenticator"),
    ("range", ["--signal", "VCU_MotorCmd_Freshness", "--value", "5"], "refused: the SecOC authenticator"),
    ("range", ["--signal", "VCU_MotorCmd_CRC", "--value", "5"], "refused: the E2E CRC is recomputed"),
    ("range", ["--signal", "VCU_MotorCmd_Counter", "--value", "5"], "refused: the real frame's E2E counter is kept"),
    # --id names the message (it was replaced by --message's default, VCU_MotorCmd, silently).
    ("range", ["--id", "VCU_BrakeCmd"], "VCU_BrakeCmd has no signal 'MotorTorqueReq'"),
    ("range", ["--secoc-keys", "/nonexistent/keys.txt"], "SecOC key file /nonexistent/keys.txt: cannot read it"),
    # Authenticated by VCU_StatusAuth, which the gateway does not re-sign: a SecOC rejection, never a range check.
    ("range", ["--message", "VCU_Status", "--signal", "VcuState", "--value", "7"],
     "VCU_Status: refused: it is authenticated by the VCU_StatusAuth frame"),
    ("range", ["--id", "VCU_Status", "--signal", "TargetSpeed", "--value", "320"], "never a range check"),
])
def test_a_fault_that_could_never_act_is_refused(gateway, name, args, said):
    r = script(name, "--control", gateway, *args)
    assert r.returncode == 1 and said in r.stderr, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr, r.stderr


def test_a_fault_that_touched_no_frame_fails_under_wait(gateway):
    r = script("drop", "--control", gateway, "--from", "plant", "--id", "MCU_State", "--duration", "0.2", "--wait")
    assert r.returncode == 1, (r.stdout, r.stderr)
    assert "acted on no frame: no frame matched: is a run going through this gateway" in r.stderr, r.stderr
    assert '"matched": 0' in r.stdout.splitlines()[-1], r.stdout  # the JSON line is still printed
    # --after delays the rule; without --wait the rule is just added.
    r = script("delay", "--control", gateway, "--delay", "0.01", "--after", "5", "--duration", "1")
    assert r.returncode == 0 and '"rule":' in r.stdout, (r.stdout, r.stderr)


@pytest.mark.parametrize("name", ["drop", "range"])
@pytest.mark.parametrize("args, said", [
    # time.sleep(1e10) raised OverflowError after the rule was added, and the rule stayed in force.
    (["--duration", "1e10"], "--duration: 1e10: give a finite number of s > 0 and at most 86400"),
    (["--after", "1e10"], "--after: 1e10: give a finite number of s >= 0 and at most 86400"),
    (["--duration", "1e300"], "at most 86400"),
    (["--duration", "-1"], "--duration: -1"),
    (["--duration", "0"], "--duration: 0"),
    (["--duration", "nan"], "--duration: nan"),
    (["--after", "-5"], "--after: -5"),
])
def test_a_gateway_script_refuses_a_bad_time_before_adding_its_rule(gateway, name, args, said):
    gw = GatewayClient(gateway)
    before = len(gw.stats()["rules"])
    r = script(name, "--control", gateway, *args, "--wait")
    assert r.returncode == 2 and said in r.stderr, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr and not r.stdout, r.stderr
    assert len(gw.stats()["rules"]) == before, "a rule was added although its time was refused"


#: A bus that cannot be joined here (no SocketCAN in the namespace): a refusal that names the option, not the
#: bus, came before the script joined it.
NO_BUS = "socketcan:evsilnone0"


@pytest.mark.parametrize("args, said", [
    (["--message", "NoSuch"], "no message 'NoSuch' in the DBC"),
    (["--message", "SIL_Tick"], "SIL_Tick is not E2E protected"),
    (["--set", "MotorTorq=250"], "has no signal 'MotorTorq'"),
    (["--set", "MotorMode=DRIV"], "MotorMode=DRIV: not a number nor one of its values (STANDBY, DRIVE"),
    (["--set", "MotorTorqueReq=99999"], "cannot carry"),
    (["--set", "MotorTorqueReq"], "--set MotorTorqueReq: give SIGNAL=VALUE"),
    # Set by spoof.py from the real frame: accepted, then silently overwritten.
    (["--set", "VCU_MotorCmd_CRC=7"], "--set VCU_MotorCmd_CRC: refused: spoof.py sets it from the real frame"),
    (["--set", "VCU_MotorCmd_Counter=3"], "--set VCU_MotorCmd_Counter: refused"),
    (["--duration", "0"], "--duration: 0: give a finite number of s > 0"),
    (["--duration", "nan"], "--duration: nan"),
    (["--duration", "-1"], "--duration: -1"),
    (["--count", "0"], "--count: 0: give a whole number of frames >= 1"),
])
def test_spoof_refuses_what_it_could_not_send_before_joining_the_bus(args, said):
    r = script("spoof", "--bus", NO_BUS, *args)
    assert r.returncode == 2 and said in r.stderr, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr and "Address family" not in r.stderr, r.stderr


@pytest.mark.parametrize("args, said", [
    (["--speed", "0"], "--speed: 0: give a finite number of times the recorded pace > 0"),
    (["--speed", "inf"], "--speed: inf"),
    (["--start", "-1"], "--start: -1"),
    (["--start", "5"], "no frame to replay"),
    (["missing.log"], "missing.log: cannot read it as a CAN log (No such file or directory)"),
])
def test_replay_refuses_what_it_could_not_send_before_joining_the_bus(tmp_path, args, said):
    log = tmp_path / "x.log"
    log.write_text("(1.000000) vcan0 0A0#0011223344556677\n")
    path = [str(tmp_path / args[0])] if args[0].endswith(".log") else [str(log), *args]
    r = script("replay", "--bus", NO_BUS, *path)
    assert r.returncode == 2 and said in r.stderr, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr and "Address family" not in r.stderr, r.stderr


@pytest.mark.parametrize("args, said", [
    (["--id", "VCU_BrakeCmd", "--message", "VCU_MotorCmd"], "name different messages"),
    (["--id", "VCU_BrakeCmd,VCU_MotorCmd"], "--id names 2 messages"),
    (["--id", "7FF"], "no message of the DBC has that ID"),
])
def test_range_refuses_an_ambiguous_message(gateway, args, said):
    r = script("range", "--control", gateway, *args)
    assert r.returncode == 2 and said in r.stderr, (r.returncode, r.stderr)


@pytest.mark.parametrize("name", ["drop", "replay"])
@pytest.mark.parametrize("given, said", [
    ("NoSuchMsg", "--id NoSuchMsg: neither a message of the DBC nor a hex CAN ID: give a message name"),
    # The DBC writes its IDs in decimal: 160 is VCU_MotorCmd there, and was taken silently as hex 0x160.
    ("160", "--id 160: read as hex, 0x160, which no message of the DBC has; in decimal, as the DBC writes IDs, it "
            "is VCU_MotorCmd (0x0A0): give --id VCU_MotorCmd or 0x0A0"),
    ("288", "it is MCU_State (0x120)"),
    ("800", "--id 800: 0x800 is past 0x7FF, the largest standard (11-bit) CAN ID"),
    ("0x1000", "past 0x7FF"),
])
def test_an_id_that_names_no_frame_of_the_bench_is_a_usage_error(gateway, tmp_path, name, given, said):
    if name == "replay":
        log = tmp_path / "x.log"
        log.write_text("(1.000000) vcan0 0A0#0011223344556677\n")
        r = script("replay", "--bus", "socketcan:evsilnone0", str(log), "--id", given)
    else:
        r = script(name, "--control", gateway, "--id", f"MCU_State,{given}")
    assert r.returncode == 2 and said in r.stderr, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr and not r.stdout, r.stderr


@pytest.mark.parametrize("given, can_id", [("MCU_State", 0x120), ("0x120", 0x120), ("120", 0x120), ("0X0a0", 0x0A0),
                                           ("200", 0x200)])
def test_an_id_is_a_name_or_hex(gateway, given, can_id):
    r = script("drop", "--control", gateway, "--id", given, "--duration", "0.1")
    assert r.returncode == 0, r.stderr
    assert GatewayClient(gateway).rule(json.loads(r.stdout.splitlines()[-1])["rule"])["ids"] == [can_id]


def test_range_rewrites_the_message_id_names(gateway):
    r = script("range", "--control", gateway, "--id", "VCU_BrakeCmd", "--signal", "HydBrakeTorqueReq", "--value",
               "30000", "--duration", "0.1")
    assert r.returncode == 0, r.stderr
    rule = json.loads(r.stdout.splitlines()[-1])["rule"]
    assert GatewayClient(gateway).rule(rule)["ids"] == [0x0A1]


@pytest.mark.parametrize("dbc_text", [None, "garbage {{{\n"])
def test_gateway_refuses_a_dbc_it_cannot_load_in_one_line(tmp_path, dbc_text):
    path = tmp_path / "net.dbc"
    if dbc_text is not None:
        path.write_text(dbc_text)
    r = subprocess.run([sys.executable, str(FAULTS / "gateway.py"), "--dbc", str(path), "--control",
                        f"evsil-gw-cli-{uuid.uuid4().hex[:8]}"], capture_output=True, text=True, timeout=60,
                       stdin=subprocess.DEVNULL)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert r.stderr.startswith(f"gateway: --dbc {path}: cannot load it as a DBC") and "Traceback" not in r.stderr, \
        r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr


@pytest.mark.parametrize("name, args", [("gateway", []), ("drop", []), ("spoof", []), ("flood", ["--duration", "1"])])
def test_an_evsil_root_that_is_no_checkout_is_a_set_up_error(tmp_path, name, args):
    env = dict(os.environ, EVSIL_ROOT=str(tmp_path / "nowhere"))
    r = subprocess.run([sys.executable, str(FAULTS / f"{name}.py"), *args], capture_output=True, text=True,
                       timeout=60, stdin=subprocess.DEVNULL, env=env)
    assert r.returncode == 2 and "Traceback" not in r.stderr, (r.returncode, r.stderr)
    assert f"EVSIL_ROOT is {tmp_path / 'nowhere'}, which is not an evsil checkout" in r.stderr, r.stderr
    assert "set EVSIL_ROOT to an evsil checkout" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
