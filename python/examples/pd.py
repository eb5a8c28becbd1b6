#!/usr/bin/env python3
"""The PD controllers of §3.3 (eqs. 21-27) in Python, with the gains of dualcam's own PD.

Run by the supervisor as a controller generation:
    dualcam swap controller --python python/examples/pd.py --run RUN
"""

import math
import sys

from dualcam.controller import Law, run

KP, KD = 0.12, 0.18  # position loop of eqs. (22)/(26)
KP_TILT, KD_TILT = 40.0, 12.0  # tilt loop of eqs. (23)/(25)
TILT_MAX = math.radians(20.0)
KP_Z, KD_Z, KP_YAW, KD_YAW = 4.0, 3.6, 4.0, 4.0  # altitude and yaw, eq. (27)


def desired_tilt(a, a_dot):
    """alpha = arcsin(a) bounded by TiltMax, and its rate (eqs. 22, 24, 26)."""
    if abs(a) >= math.sin(TILT_MAX):
        return math.copysign(TILT_MAX, a), 0.0
    return math.asin(a), a_dot / math.sqrt(1.0 - a * a)


class Pd(Law):
    def __init__(self, vehicle):
        super().__init__(vehicle)
        self.last_u1 = vehicle.g  # the previous thrust, for the model's x'' and y''
        self.tilt = None  # the desired (roll, pitch) of the last step

    def seed(self, last_u):
        if math.isfinite(last_u[0]):
            self.last_u1 = last_u[0]

    def tilt_target(self):
        return self.tilt

    def step(self, est, sp, dt):
        roll, pitch, yaw = est.euler
        e = [p - s for p, s in zip(est.position, sp.position)]
        ed = [v - s for v, s in zip(est.velocity, sp.velocity)]
        u1p = self.last_u1
        xdd = u1p * (math.cos(yaw) * math.sin(pitch) * math.cos(roll) + math.sin(yaw) * math.sin(roll))
        ydd = u1p * (math.sin(yaw) * math.sin(pitch) * math.cos(roll) - math.cos(yaw) * math.sin(roll))
        d = [x / max(u1p, 1.0) for x in est.disturbance]
        pitch_d, pitch_rate_d = desired_tilt(-KP * e[0] - KD * ed[0] - d[0], -KP * ed[0] - KD * xdd)  # eq. 26
        roll_d, roll_rate_d = desired_tilt(KP * e[1] + KD * ed[1] + d[1], KP * ed[1] + KD * ydd)  # eqs. 22, 24
        pitch_acc = KP_TILT * (pitch_d - pitch) + KD_TILT * (pitch_rate_d - est.euler_rates[1])  # eq. 25
        roll_acc = KP_TILT * (roll_d - roll) + KD_TILT * (roll_rate_d - est.euler_rates[0])  # eq. 23
        tilt = max(math.cos(pitch) * math.cos(roll), 0.5)
        u1 = (self.vehicle.g - est.disturbance[2] + KP_Z * (sp.position[2] - est.position[2]) + KD_Z * (sp.velocity[2] - est.velocity[2])) / tilt
        yaw_err = math.remainder(sp.yaw - yaw, 2.0 * math.pi)
        u4 = KP_YAW * yaw_err + KD_YAW * (sp.yaw_rate - est.euler_rates[2])  # eq. 27
        u = self.vehicle.limit([u1, pitch_acc / self.vehicle.arm, roll_acc / self.vehicle.arm, u4])
        if math.isfinite(u[0]):
            self.last_u1 = u[0]
        self.tilt = (roll_d, pitch_d)
        return u


if __name__ == "__main__":
    sys.exit(run(Pd))
