"""The VCU's UDS server on real SocketCAN: udsoncan + can-isotp on python-can's ``socketcan``
interface, and can-utils' ``isotpsend``/``isotprecv`` on the kernel's ISO-TP sockets (CAN_ISOTP).

One real-time bench, both nodes on vcan0 (harness VmBench, topology direct). Requirements:

- udsoncan reads the VIN (a multi-frame response) and the VCU state, and after the plant is
  frozen for 0.3 s finds U0110-87 (lost communication with the MCU) confirmed, then clears it;
- the kernel's ISO-TP stack (another implementation: flow control by the kernel) gets the same
  VIN with ``isotpsend``/``isotprecv``.

A subset of tests/python/test_uds_interop.py (the security access, calibration write and
scripts/read-dtcs.py are tested there, on UDP): the bench start and Python imports are slow under
emulation (about 40 s for this file on a loaded host). Timing is not judged here: the tester's
timeouts are generous.
"""

from __future__ import annotations

import subprocess
import time

import pytest

import vmlib
from vmlib import Background, tool

VIN = "WEVSTB00000000017"
BENCH_S = 150.0


@pytest.fixture(scope="module")
def bench(vcan, tmp_path_factory):
    from vmbench import VmBench

    b = VmBench(tmp_path_factory.mktemp("uds"), topology="direct", duration=BENCH_S)
    with b:
        b.expect("VCU_Status", {"VcuState": "DRIVE"}, timeout=60)
        yield b


def client(bus):
    import isotp
    import udsoncan
    from udsoncan.client import Client
    from udsoncan.connections import PythonIsoTpConnection

    cfg = dict(udsoncan.configs.default_client_config)
    cfg["data_identifiers"] = {0xF190: udsoncan.AsciiCodec(17), 0x0102: ">B"}
    cfg["request_timeout"] = 5.0
    cfg["p2_timeout"] = 3.0
    cfg["use_server_timing"] = False
    addr = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=0x7E0, rxid=0x7E8)
    stack = isotp.CanStack(bus, address=addr, params={"tx_padding": 0xCC, "blocking_send": False,
                                                      "rx_flowcontrol_timeout": 3000,
                                                      "rx_consecutive_frame_timeout": 3000})
    return Client(PythonIsoTpConnection(stack), config=cfg)


def test_udsoncan_on_socketcan_reads_vin_and_a_dtc_after_a_frozen_plant(bench):
    import can

    bus = can.Bus(interface="socketcan", channel=vmlib.VCU_IFACE,
                  can_filters=[{"can_id": 0x7E8, "can_mask": 0x7FF, "extended": False}])
    try:
        with client(bus) as c:
            assert c.read_data_by_identifier(0xF190).service_data.values[0xF190] == VIN
            bench.freeze("plant", 0.3)
            bench.expect("VCU_Status", {"VcuState": "DEGRADED"}, timeout=30)
            found = {d.id: d.status for d in c.get_dtc_by_status_mask(0x08).service_data.dtcs}
            assert 0xC11087 in found and found[0xC11087].confirmed, {hex(k): v for k, v in found.items()}
            c.clear_dtc(0xFFFFFF)
            found = [d.id for d in c.get_dtc_by_status_mask(0x08).service_data.dtcs]
            assert 0xC11087 not in found, found
    finally:
        bus.shutdown()


def test_kernel_isotp_sockets_get_the_vin(bench, tmp_path):
    if subprocess.run(["modprobe", "can-isotp"], capture_output=True).returncode != 0:
        pytest.skip("the guest kernel has no can-isotp module")
    recv = [tool("isotprecv"), "-s", "7E0", "-d", "7E8", "-p", "CC:CC", vmlib.VCU_IFACE]
    with Background(recv, tmp_path / "isotprecv.out") as r:
        time.sleep(1.0)  # the socket is bound before the request leaves
        send = subprocess.run([tool("isotpsend"), "-s", "7E0", "-d", "7E8", "-p", "CC:CC", vmlib.VCU_IFACE],
                              input="22 F1 90\n", capture_output=True, text=True, timeout=30)
        assert send.returncode == 0, send.stderr
        assert r.p.wait(60) == 0, r.stderr()
    got = (tmp_path / "isotprecv.out").read_text().split()
    assert got[:3] == ["62", "F1", "90"], got
    assert bytes(int(x, 16) for x in got[3:]).decode() == VIN
