"""Land detector, as PX4's multicopter land detector reads the vehicle (any mode, not only LAND).

Landed when, for LNDMC_TRIG_TIME, the vehicle is still (vertical speed below LNDMC_Z_VEL_MAX,
horizontal below LNDMC_XY_VEL_MAX) while the position loop asks for less thrust than
LNDMC_LOW_T_THR of hover (PX4's "low thrust": something under the vehicle is carrying it). In
the air a low thrust demand always comes with a vertical acceleration, so it cannot hold for a
second with the vehicle at rest. Sans-IO: `update(now_us, state, thrust_n)`.
"""

from __future__ import annotations

import math


class LandDetector:
    def __init__(self, params):
        self.params = params
        self._since: int | None = None

    def reset(self) -> None:
        self._since = None

    def update(self, now_us: int, vel_ned_m_s, thrust_n: float) -> bool:
        """True once the vehicle counts as landed."""
        p = self.params
        hover_n = p["VEH_MASS_KG"] * 9.80665
        still = (abs(vel_ned_m_s[2]) < p["LNDMC_Z_VEL_MAX"]
                 and math.hypot(vel_ned_m_s[0], vel_ned_m_s[1]) < p["LNDMC_XY_VEL_MAX"])
        low_thrust = thrust_n < p["LNDMC_LOW_T_THR"] * hover_n
        if not (still and low_thrust):
            self._since = None
            return False
        if self._since is None:
            self._since = now_us
        return now_us - self._since >= p["LNDMC_TRIG_TIME"] * 1e6
