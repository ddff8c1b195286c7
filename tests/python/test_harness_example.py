"""How to test your own control change: a few lines with the `bench` fixture.

Run: scripts/netns-run .venv/bin/python -m pytest -q tests/python/test_harness_example.py
"""

from evsil_harness.measure import vcu_safe


def test_cruise_then_plant_loss_stops_the_torque(bench):
    b = bench(scenario={"cycle": {"step_kmh": 30.0, "duration_s": 60.0}}, topology="gateway")
    b.expect("ESC_State", lambda r: r["VehicleSpeed"] > 29.5, timeout=6)        # your strategy drives
    b.gateway.drop(source="plant", duration=0.2)                                  # a fault
    b.expect("VCU_MotorCmd", lambda r: r["MotorMode"] == "SAFE_OFF", timeout=1)  # its reaction
    b.stop()
    log = b.log("vcu")                                                           # kernel time stamps
    react = log.first("VCU_MotorCmd", vcu_safe, after=log.start)
    last = log.last("ESC_State", before=react.t)
    assert (react.t - last.t) * 1e3 <= 40.0
    b.check_health()                                                             # no crash, complete logs
