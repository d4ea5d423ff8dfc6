"""ORBIT (MAV_CMD_DO_ORBIT), as PX4's FlightTaskOrbit.

Parameters: param1 radius (m; its sign the direction, positive clockwise seen from above, NaN
keeps the current), param2 tangential velocity (m/s, NaN keeps; its sign also sets the
direction), param3 yaw behaviour (ORBIT_YAW_BEHAVIOUR: 0 front to the centre, 1 initial heading,
2 uncontrolled, 3 front along the tangent, 4 RC-controlled, flown as 1 without sticks), x/y the
centre (latitude / longitude; NaN or 0 = here), z the altitude (AMSL; NaN keeps the current).
The radius is kept within [1, MC_ORBIT_RAD_MAX] and the velocity below MPC_XY_VEL_MAX and below
sqrt(ORBIT_ACC_SHARE MPC_ACC_HOR r) (PX4: a small radius matters more than a high velocity; PX4
lets the centripetal acceleration use all of MPC_ACC_HOR, here some is kept for the speed ramp
and the tracking, which the shaping layer's limits would otherwise cut).

The vehicle first flies to the nearest point of the circle at MPC_XY_CRUISE (PX4's approach
line), then orbits: the setpoint is the circle itself (position, velocity, the centripetal and
tangential acceleration), its speed ramping up at ORBIT_SPEED_ACC, so it is a feasible stream the
shaping layer follows without lag. A new DO_ORBIT while
orbiting changes the circle and approaches it again. PX4 reports the mode as POSCTL / ORBIT.
"""

from __future__ import annotations

import math

from autopilot.modes.base import ACCEPTED, FlightMode, R, Result, auto_limits, position_setpoint
from autopilot.limits import motion_limits
from autopilot.topics import TrajectorySetpoint

YAW_FRONT_TO_CENTER, YAW_HOLD_INITIAL, YAW_UNCONTROLLED, YAW_FRONT_TANGENT, YAW_RC = 0, 1, 2, 3, 4
ORBIT_SPEED_ACC = 1.0  # m/s^2, the tangential speed ramp at the start of the circle
ORBIT_ACC_SHARE = 0.7  # of MPC_ACC_HOR, what the centripetal acceleration may use


class OrbitMode(FlightMode):
    name = "ORBIT"

    def __init__(self, c):
        super().__init__(c)
        self.center = (0.0, 0.0)
        self.radius = 1.0
        self.velocity = 1.0  # signed: > 0 clockwise
        self.yaw_behaviour = YAW_FRONT_TO_CENTER
        self.alt_d = 0.0
        self.initial_yaw = 0.0
        self.phase = "approach"
        self._angle = 0.0
        self._speed = 0.0
        self._last_us = 0
        self._approach_to = (0.0, 0.0, 0.0)
        self._pending = None

    def configure(self, radius: float, velocity: float, yaw_behaviour: float, center_ne, alt_d: float) -> str:
        """Set the next circle (NaN keeps a value); returns why it cannot be flown ("" if it can)."""
        c = self.c
        active = c.mode is self
        r = abs(radius) if math.isfinite(radius) else (self.radius if active else 1.0)
        v = abs(velocity) if math.isfinite(velocity) else (abs(self.velocity) if active else 1.0)
        clockwise = (radius > 0 if math.isfinite(radius) and radius != 0 else
                     (self.velocity > 0 if active else True))
        if math.isfinite(velocity) and velocity < 0:
            clockwise = not clockwise
        r = min(max(r, 1.0), c.params["MC_ORBIT_RAD_MAX"])
        v = min(v, 0.99 * c.params["MPC_XY_VEL_MAX"], math.sqrt(ORBIT_ACC_SHARE * c.params["MPC_ACC_HOR"] * r))
        yb = int(yaw_behaviour) if math.isfinite(yaw_behaviour) else (self.yaw_behaviour if active else 0)
        if not 0 <= yb <= 4:
            return f"orbit: yaw behaviour {yb} unknown (0..4)"
        here = c.pos()
        center = center_ne if center_ne is not None else ((self.center if active else (here[0], here[1])))
        alt = alt_d if math.isfinite(alt_d) else (self.alt_d if active else here[2])
        reason = c.geofence_violation((center[0], center[1], alt))
        if reason:
            return f"orbit: {reason}"
        self._pending = (tuple(center), r, v if clockwise else -v, yb, alt)
        return ""

    def enter(self, now_us: int) -> Result:
        c = self.c
        if not c.armed or c.landed:
            return Result(R.MAV_RESULT_TEMPORARILY_REJECTED, "Orbit denied: not flying")
        if self._pending is None:
            self.configure(math.nan, math.nan, math.nan, None, math.nan)
        self._start(now_us)
        return ACCEPTED

    def recommand(self, now_us: int) -> None:
        """A new DO_ORBIT while orbiting: the new circle is approached again."""
        self._start(now_us)

    def _start(self, now_us: int) -> None:
        c = self.c
        self.center, self.radius, self.velocity, self.yaw_behaviour, self.alt_d = self._pending
        self._pending = None
        self.initial_yaw = c.ref_yaw()
        here = c.ref_pos()
        dn, de = here[0] - self.center[0], here[1] - self.center[1]
        d = math.hypot(dn, de)
        self._angle = math.atan2(de, dn) if d > 1e-3 else 0.0
        self._approach_to = (self.center[0] + self.radius * math.cos(self._angle),
                             self.center[1] + self.radius * math.sin(self._angle), self.alt_d)
        self.phase = "approach"
        c.core.set_attitude_target(None)
        yaw = math.atan2(self._approach_to[1] - here[1], self._approach_to[0] - here[0]) \
            if math.dist(here[:2], self._approach_to[:2]) > 1.0 else self._yaw_on_circle(self._angle)
        c.core.set_trajectory_setpoint(position_setpoint(now_us, self._approach_to, yaw, auto_limits(c)))

    def _yaw_on_circle(self, angle: float) -> float:
        b = self.yaw_behaviour
        if b == YAW_FRONT_TO_CENTER:
            return angle + math.pi
        if b == YAW_FRONT_TANGENT:
            return angle + (math.pi / 2 if self.velocity > 0 else -math.pi / 2)
        if b == YAW_UNCONTROLLED:
            return math.nan
        return self.initial_yaw

    def update(self, now_us: int, dt_s: float) -> None:
        c = self.c
        if self.phase == "approach":
            ref = c.core.bus.reference
            if ref is None or not c.shaper_locked() or math.dist(ref.pos_ned_m, self._approach_to) > 0.05:
                return
            self.phase = "orbit"
            self._speed = 0.0
            self._last_us = now_us
        dt = (now_us - self._last_us) * 1e-6
        self._last_us = now_us
        target = abs(self.velocity)
        a_t = ORBIT_SPEED_ACC if self._speed < target else 0.0
        self._speed = min(target, self._speed + ORBIT_SPEED_ACC * dt)
        sign = 1.0 if self.velocity > 0 else -1.0
        r, (cn, ce) = self.radius, self.center
        w = sign * self._speed / r
        self._angle += w * dt
        a = self._angle
        ca, sa = math.cos(a), math.sin(a)
        pos = (cn + r * ca, ce + r * sa, self.alt_d)
        vel = (-r * w * sa, r * w * ca, 0.0)
        at = sign * a_t  # tangential, along the direction of motion
        acc = (-r * w * w * ca - at * sa, -r * w * w * sa + at * ca, 0.0)
        yaw = self._yaw_on_circle(a)
        yaw_rate = w if self.yaw_behaviour in (YAW_FRONT_TO_CENTER, YAW_FRONT_TANGENT) else math.nan
        c.core.set_trajectory_setpoint(TrajectorySetpoint(now_us, pos, vel, acc, yaw, yaw_rate,
                                                          motion_limits(c.params, "auto")))
