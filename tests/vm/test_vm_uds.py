"""The VCU's UDS server on real SocketCAN: udsoncan + can-isotp on python-can's ``socketcan``
interface, and can-utils' ``isotpsend``/``isotprecv`` on the kernel's ISO-TP sockets (CAN_ISOTP).

One real-time bench, both nodes on vcan0 (harness VmBench, topology direct), the tester of the
harness (evsil_harness.uds) as in tests/python/test_uds_interop.py. Requirements, in the order a
test engineer works:

- udsoncan enters the extended session, reads the VIN (a multi-frame response) and live values
  that agree with the bus;
- after the plant is frozen for 0.3 s it finds U0110-87 (lost communication with the MCU)
  confirmed, then clears it;
- security access (a wrong key refused with 0x35, then unlocked) and a calibration write
  (driver Kp = 0) that makes the driver let go of the pedals on the bus, and back;
- the kernel's ISO-TP stack (another implementation: flow control by the kernel) gets the same
  VIN with ``isotpsend``/``isotprecv``.

scripts/read-dtcs.py is tested on UDP only. Timing is not judged here (software emulation):
the tester's timeouts are generous.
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


@pytest.fixture(scope="module")
def client(bench):
    import can
    from evsil_harness.uds import RESPONSE_ID, uds_client

    bus = can.Bus(interface="socketcan", channel=vmlib.VCU_IFACE,
                  can_filters=[{"can_id": RESPONSE_ID, "can_mask": 0x7FF, "extended": False}])
    try:
        with uds_client(bus, request_timeout=5.0, p2_timeout=3.0,
                    isotp_params={"rx_flowcontrol_timeout": 3000, "rx_consecutive_frame_timeout": 3000}) as c:
            yield c
    finally:
        bus.shutdown()


def test_udsoncan_on_socketcan_session_vin_and_live_values(bench, client):
    import udsoncan
    from evsil_harness.uds import SPEED_DID, STATE_DID, VIN_DID

    c = client
    r = c.change_session(udsoncan.services.DiagnosticSessionControl.Session.extendedDiagnosticSession)
    assert (r.service_data.p2_server_max, r.service_data.p2_star_server_max) == (0.05, 5.0)
    assert c.read_data_by_identifier(VIN_DID).service_data.values[VIN_DID] == VIN
    v = c.read_data_by_identifier([SPEED_DID, STATE_DID]).service_data.values
    bus_speed = bench.expect("ESC_State", timeout=10)["VehicleSpeed"]
    assert abs(v[SPEED_DID] - bus_speed) < 2.0, (v, bus_speed)
    assert v[STATE_DID] == 2, v  # DRIVE


def test_udsoncan_on_socketcan_finds_a_dtc_after_a_frozen_plant(bench, client):
    c = client
    bench.freeze("plant", 0.3)
    bench.expect("VCU_Status", {"VcuState": "DEGRADED"}, timeout=30)
    found = {d.id: d.status for d in c.get_dtc_by_status_mask(0x08).service_data.dtcs}
    assert 0xC11087 in found and found[0xC11087].confirmed, {hex(k): v for k, v in found.items()}
    c.clear_dtc(0xFFFFFF)
    found = [d.id for d in c.get_dtc_by_status_mask(0x08).service_data.dtcs]
    assert 0xC11087 not in found, found


def test_security_access_and_a_calibration_write_over_socketcan(bench, client):
    import struct

    import udsoncan
    from evsil_harness.uds import KP_DID, key_for
    from udsoncan.exceptions import NegativeResponseException

    c = client
    c.change_session(udsoncan.services.DiagnosticSessionControl.Session.extendedDiagnosticSession)
    with pytest.raises(NegativeResponseException) as e:
        c.write_data_by_identifier(KP_DID, 0.0)
    assert e.value.response.code == 0x33, "locked"
    seed = c.request_seed(1).service_data.seed
    with pytest.raises(NegativeResponseException) as e:
        c.send_key(2, struct.pack(">I", key_for(struct.unpack(">I", seed)[0]) ^ 1))
    assert e.value.response.code == 0x35, "invalid key, attempts left"
    c.unlock_security_access(1)
    assert c.read_data_by_identifier(KP_DID).service_data.values[KP_DID] == pytest.approx(5.0)
    bench.expect("VCU_Status", {"VcuState": "DRIVE"}, timeout=60)
    # Kp = 0 (Ki = 0): the driver model lets go of both pedals, on the bus.
    c.write_data_by_identifier(KP_DID, 0.0)
    bench.expect("VCU_Status", lambda r: r["ThrottlePedal"] == 0 and r["BrakePedal"] == 0, timeout=10)
    c.write_data_by_identifier(KP_DID, 5.0)
    bench.expect("VCU_Status", lambda r: r["ThrottlePedal"] > 0 or r["BrakePedal"] > 0, timeout=10)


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
