#!/usr/bin/env python3
"""A PI speed controller as the VCU under test, on evsil_harness.client.LockstepNode.

    evsil run nedc --vcu ".venv/bin/python examples/vcu-python/vcu.py"      (inside scripts/netns-run on UDP)

It follows the drive cycle evsil run writes to EVSIL_CYCLE, reads ESC_State.VehicleSpeed and the
torque capability in MCU_State, and sends VCU_MotorCmd, VCU_BrakeCmd and VCU_Status each tick
(E2E, and SecOC where the network has it, done by the library). The same law as examples/vcu-c.
"""

import os
import pathlib
import sys

try:
    from evsil_harness.client import LockstepNode, interpolate, read_cycle
except ImportError:  # run from a checkout without the harness installed
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "harness"))
    from evsil_harness.client import LockstepNode, interpolate, read_cycle

NM_PER_MPS2 = 45.0   # motor torque per m/s^2 of the default vehicle: the feed-forward
GEAR_RATIO = 11.886  # motor torque -> wheel torque, for the hydraulic brake's share


class PiVcu(LockstepNode):
    def __init__(self, *a, kp=150.0, ki=50.0, **kw):
        super().__init__(*a, **kw)
        self.kp, self.ki, self.integral = kp, ki, 0.0
        self.cycle = read_cycle()
        # Where the look-ups of now, now + 0.5 s and now - 0.5 s last stopped: each tick moves them a row or
        # two instead of scanning the cycle from its start (range-cltc's has some 359 000 rows).
        self.hints = ([1], [1], [1])

    def target(self, t, which=0):
        return interpolate(self.cycle, t, self.hints[which])

    def tick(self, now, frames):
        esc, mcu, bms = self.latest("ESC_State"), self.latest("MCU_State"), self.latest("BMS_State")
        target = self.target(now)
        accel = (self.target(now + 0.5, 1) - self.target(now - 0.5, 2)) / 3.6
        torque = hyd = 0.0
        ready = esc is not None and mcu is not None and bms is not None
        if ready:
            speed = esc["VehicleSpeed"]
            e = target - speed
            if target < 0.1 and speed < 0.5:
                self.integral, hyd = 0.0, 400.0  # standstill: hold with the brake
            else:
                self.integral = max(-100.0, min(100.0, self.integral + self.ki * e * 0.01))
                u = self.kp * e + self.integral + NM_PER_MPS2 * accel
                if u >= 0:
                    torque = min(u, mcu["MotorTorqueMaxDrive"])
                else:
                    torque = max(u, -mcu["MotorTorqueMaxRegen"])
                    hyd = (torque - u) * GEAR_RATIO
        mode = (2 if torque < 0 else 1) if ready else 0
        throttle = 100.0 * torque / mcu["MotorTorqueMaxDrive"] if ready and torque > 0 and mcu["MotorTorqueMaxDrive"] > 0 else 0.0
        brake = min(100.0, (hyd / GEAR_RATIO - min(torque, 0.0)) / 3.0) if (torque < 0 or hyd > 0) else 0.0
        return [
            *self.message("VCU_MotorCmd", {"MotorMode": mode, "MotorTorqueReq": torque}),
            *self.message("VCU_BrakeCmd", {"HydBrakeTorqueReq": hyd}),
            *self.message("VCU_Status", {"VcuState": 2 if ready else 0, "ThrottlePedal": throttle,
                                         "BrakePedal": brake, "TargetSpeed": max(0.0, target)}),
        ]


if __name__ == "__main__":
    kp = float(os.environ.get("VCU_KP", "150"))
    ki = float(os.environ.get("VCU_KI", "50"))
    sys.exit(PiVcu.from_args(kp=kp, ki=ki).run())
