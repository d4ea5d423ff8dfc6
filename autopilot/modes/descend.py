"""DESCEND: PX4's navigation-failure fallback (FlightTaskDescend), a failsafe-only mode.

Entered when the active mode flies on the local position and there is none (the failsafe table's
navigation-failure row): Hold, Return and Land all need a position, so what is left is to come down
level. With a height estimate the height loop alone descends at MPC_LAND_SPEED (roll and pitch
level, no horizontal position control: `FlightCore.set_level`) and the land detector ends it,
judged on the vertical speed only (the horizontal estimate is what failed). Without a height
either, it is open loop as PX4's: level, a thrust DESCEND_ACCEL_M_S2 below the weight, and the
landing is seen from the IMU alone (specific force back at gravity and small rates for 1 s).
PX4 reports it as AUTO_LAND (get_px4_custom_mode); so does this one (commander.REPORTED_AS).
"""

from __future__ import annotations

import math

from autopilot.modes.base import ACCEPTED, FlightMode, R, Result, auto_limits
from autopilot.topics import AttitudeTarget, TrajectorySetpoint

G_M_S2 = 9.80665
DESCEND_ACCEL_M_S2 = 0.3  # PX4's FlightTaskDescend without a height estimate: a constant downward acceleration
REST_TIME_US = 1_000_000


class DescendMode(FlightMode):
    name = "DESCEND"
    level_only = True  # the land detector ignores the horizontal speed

    def __init__(self, c):
        super().__init__(c)
        self.open_loop = False
        self._rest_since: int | None = None

    def enter(self, now_us: int) -> Result:
        c = self.c
        core = c.core
        st = core.bus.state
        self.open_loop = not core.estimator_health(now_us).height_valid or st is None
        self._rest_since = None
        yaw = st.yaw_rad if st is not None else 0.0
        if self.open_loop:
            m = c.params["VEH_MASS_KG"]
            thrust = m * (G_M_S2 - DESCEND_ACCEL_M_S2) / core.position.thrust_full_n
            core.set_attitude_target(AttitudeTarget(now_us, 0.0, 0.0, yaw, thrust))
        else:
            core.set_attitude_target(None)
            core.set_level(True)
            self._setpoint(now_us, yaw)
        return ACCEPTED

    def _setpoint(self, now_us: int, yaw: float) -> None:
        v = self.c.params["MPC_LAND_SPEED"]
        self.c.core.set_trajectory_setpoint(TrajectorySetpoint(
            now_us, (math.nan, math.nan, math.nan), (0.0, 0.0, v), (math.nan,) * 3, yaw, math.nan,
            auto_limits(self.c, speed_down_m_s=v)))

    def update(self, now_us: int, dt_s: float) -> None:
        c = self.c
        if not self.open_loop or c.landed:
            return
        # Without a height the land detector has only the IMU: at rest on the ground the specific
        # force is gravity (in the descent it is g - 0.3 m/s^2) and the rates are small.
        sens = c.core.sensors.imu
        acc, gyro = sens.value if sens.present else ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        f = math.sqrt(sum(a * a for a in acc))
        rest = abs(f - G_M_S2) < 0.5 * DESCEND_ACCEL_M_S2 and max(abs(w) for w in gyro) < 0.1
        if not rest:
            self._rest_since = None
        elif self._rest_since is None:
            self._rest_since = now_us
        elif now_us - self._rest_since > REST_TIME_US:
            c.touched_down(now_us, c.core.bus.state)

    def exit(self, now_us: int) -> None:
        core = self.c.core
        core.set_level(False)
        if self.open_loop:
            core.set_attitude_target(None)
        self.open_loop = False

    def landed_phase(self) -> int | None:
        return R.MAV_LANDED_STATE_LANDING
