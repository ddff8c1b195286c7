"""SocketCAN specifics through evsil's processes: error frames, kernel filters (CAN_RAW_FILTER).

(Kernel receive times of evsil's transport, ``RxFrame.timestamp``: the Rust tests
``socketcan::vcan_tests`` in dbc/bus/src/socketcan.rs, which scripts/vm/ci.sh runs in the VM;
candump and evsil agreeing on each frame's kernel time: test_vm_run.py, test_vm_canutils.py.)

Requirements:
- ``evsil dump --bus socketcan:vcan0`` receives error frames (from python-can's socketcan
  interface) unless ``--no-error-frames``; they are counted as frames and never decoded as data;
  with ``--no-error-frames`` the kernel does not deliver them at all;
- the node processes open the bus with their receive filters (``evsil_node::process::filters_for``):
  on SocketCAN a frame with a foreign ID never reaches them (their ``bus_stats.filtered`` stays 0,
  and so do the plant's unknown-ID and error-frame counters), while on UDP the same frames are
  received and dropped in user space (counted as ``filtered``).
"""

from __future__ import annotations

import time

import pytest

import vmlib
from vmlib import Background, figure, load_json, read_lines, run

#: A decodable frame: MCU_State (the content does not matter to dump --decode).
MCU_STATE = "120#FA00F401C0E42400"
ERROR_CLASS = 0x004  # CAN_ERR_CRTL
ERROR_DATA = bytes([0, 0x01, 0, 0, 0, 0, 0, 0])  # controller problem: RX buffer overflow


def _send_error_and_data(channel: str) -> None:
    import can

    with can.Bus(interface="socketcan", channel=channel) as bus:
        bus.send(can.Message(arbitration_id=ERROR_CLASS, is_error_frame=True, is_extended_id=False,
                             data=ERROR_DATA))
        bus.send(can.Message(arbitration_id=0x120, is_extended_id=False,
                             data=bytes.fromhex(MCU_STATE.split("#")[1])))


@pytest.mark.parametrize("errors", [True, False], ids=["error-frames", "no-error-frames"])
def test_error_frames_from_python_can_are_counted_not_decoded(evsil, tmp_path, errors):
    want = 2 if errors else 1
    argv = [evsil, "dump", "--bus", f"socketcan:{vmlib.VCU_IFACE}", "--decode", "-n", want]
    if not errors:
        argv.append("--no-error-frames")
    with Background(argv, tmp_path / "dump.out") as dump:
        dump.wait_for("listening on")
        _send_error_and_data(vmlib.VCU_IFACE)
        assert dump.p.wait(60) == 0, dump.stderr()
    text = (tmp_path / "dump.out").read_text()
    lines = [ln for ln in text.splitlines() if ln.startswith("(")]
    expect = ([f"20000004#{ERROR_DATA.hex().upper()}"] if errors else []) + [MCU_STATE]
    assert [ln.split()[2] for ln in lines] == expect, text
    # Only the data frame is decoded: one MCU_State block, nothing after the error frame's line.
    assert text.count("MCU_State(") == 1, text
    if errors:
        after_error = text.split(lines[0], 1)[1].lstrip("\n")
        assert after_error.startswith(lines[1]), f"the error frame was decoded as data:\n{text}"
    stats = dump.stderr()
    assert f"{want} frames received (count reached)" in stats, stats
    # Without error frames the kernel kept them out: nothing for user space to filter.
    assert "filtered 0" in stats and "malformed 0" in stats, stats


def _foreign_frames(n: int) -> list[str]:
    """n frames of each kind no node reads: a standard and an extended ID outside the DBC, an error frame."""
    out = []
    for i in range(n):
        out += [f"{vmlib.FOREIGN_STD:03X}#{i:02X}00", f"{vmlib.FOREIGN_EXT:08X}#{i:02X}01",
                f"20000004#{ERROR_DATA.hex().upper()}"]
    return out


def _run_with_foreign_frames(evsil, workdir, bus: str, n: int) -> dict:
    """The filters scenario in real time on ``bus``; once the plant ticks, 3n foreign frames.

    A second ``evsil dump`` (error frames on, only the foreign IDs) records what was injected:
    the run's own recorder does not ask for error frames.
    """
    scenario = vmlib.ROOT / "tests" / "vm" / "scenarios" / "filters-4s.toml"
    ids = f"{vmlib.FOREIGN_STD:03X},{vmlib.FOREIGN_EXT:08X}"
    with Background([evsil, "dump", "--bus", bus, "--id", ids, "--log", workdir / "foreign.log", "--quiet"],
                    workdir / "foreign.out") as spy, \
            Background([evsil, "run", scenario, "--realtime", "--bus", bus, "--out", workdir / "run", "-q"],
                       workdir / "run.out") as r:
        spy.wait_for("listening on")
        # The first SIL_Tick on the bus: both nodes are up (they share one start instant).
        with Background([evsil, "dump", "--bus", bus, "--id", "700", "-n", "1"], workdir / "tick.out") as tick:
            tick.wait_for("listening on")
            assert tick.p.wait(60) == 0, f"no SIL_Tick on {bus}: {r.stderr()[-2000:]}"
        time.sleep(0.3)
        run([evsil, "send", "--bus", bus, "--gap-ms", "20", *_foreign_frames(n)], workdir, "send").check()
        rc = r.p.wait(120)
        spy.stop()
    assert rc in (0, 1), r.stderr()[-2000:]
    d = workdir / "run"
    return {"rc": rc, "summary": load_json(d / "summary.json"), "plant": load_json(d / "plant.json"),
            "vcu": load_json(d / "vcu.json"), "log": read_lines(d / "bus.log"),
            "foreign": read_lines(workdir / "foreign.log"), "stderr": r.stderr()}


@pytest.fixture(scope="module")
def foreign(evsil, tmp_path_factory):
    n = 5
    out = {"n": n}
    for name, bus in (("socketcan", f"socketcan:{vmlib.VCU_IFACE}"), ("udp", "udp")):
        out[name] = _run_with_foreign_frames(evsil, tmp_path_factory.mktemp(f"foreign-{name}", numbered=False),
                                             bus, n)
    return out


def test_foreign_frames_were_on_the_bus_during_the_run(foreign):
    n = foreign["n"]
    for name in ("socketcan", "udp"):
        r = foreign[name]
        assert [ln.frame for ln in r["foreign"]] == _foreign_frames(n), (name, r["foreign"])
        plant_ticks = [ln.t for ln in r["log"] if ln.frame.startswith("700#")]
        assert plant_ticks[0] < r["foreign"][0].t and r["foreign"][-1].t < plant_ticks[-1], (
            f"{name}: the foreign frames were not sent while the plant ticked")
        assert r["summary"]["scenario_completed"], r["stderr"][-1500:]
        # The run's recorder has no ID filter: the foreign data frames are in bus.log too.
        assert r["summary"]["frames_logged"]["other"] == 2 * n, (name, r["summary"]["frames_logged"])


def test_kernel_filters_keep_foreign_ids_out_of_the_node_processes(foreign):
    n = 3 * foreign["n"]
    for node in ("plant", "vcu"):
        can_st, udp_st = foreign["socketcan"][node]["bus_stats"], foreign["udp"][node]["bus_stats"]
        figure("foreign IDs", f"{node} bus_stats.filtered (SocketCAN / UDP)", f"{can_st['filtered']} / "
               f"{udp_st['filtered']}", "frames", f"0 / {n}")
        assert can_st["filtered"] == 0, f"SocketCAN: {node} saw foreign frames in user space: {can_st}"
        assert udp_st["filtered"] == n, f"UDP: {node} should have dropped the {n} foreign frames itself: {udp_st}"
        assert can_st["malformed"] == udp_st["malformed"] == 0
    for name in ("socketcan", "udp"):
        c = foreign[name]["plant"]["counters"]
        assert (c["rx_unknown_id"], c["rx_error_frames"]) == (0, 0), (name, c)
        assert foreign[name]["vcu"]["counters"]["rx_unknown_id"] == 0, (name, foreign[name]["vcu"]["counters"])
