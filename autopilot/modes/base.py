"""What every flight mode shares: the result of a request, the events for the ground links, the
mode interface, and the setpoint helpers.

A mode is a module shell: it reads parameters and the vehicle state through the commander (its
`c`), decides what the body should do, and publishes a TrajectorySetpoint, an AttitudeTarget or
an end-effector target on the flight core. The shaping layer makes any of them flyable; a mode
never shapes. The commander owns the modes, switches between them and runs the failsafes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, NamedTuple

from mavlink_dialect import mavlink

from autopilot.limits import motion_limits
from autopilot.topics import TrajectorySetpoint

if TYPE_CHECKING:
    from autopilot.commander import Commander

R = mavlink


class Result(NamedTuple):
    result: int  # MAV_RESULT
    reason: str = ""


ACCEPTED = Result(R.MAV_RESULT_ACCEPTED)


@dataclass
class Events:
    texts: list[tuple[int, str]] = field(default_factory=list)  # (MAV_SEVERITY, text)
    mode_changed: bool = False

    def say(self, severity: int, text: str) -> None:
        self.texts.append((severity, text))


class FlightMode:
    """One PX4 navigation state. `enter` may refuse; `update` runs at the commander's rate while
    the mode is active; `landed_phase` is MAV_LANDED_STATE_TAKEOFF / _LANDING while the mode
    climbs off or descends to the ground (EXTENDED_SYS_STATE reports it, as PX4)."""

    name = ""
    needs_manual_input = False
    flies_at_cruise = False  # a DO_CHANGE_SPEED re-flies its setpoint at the new speed
    level_only = False  # no horizontal position control (Descend): the land detector ignores the horizontal speed

    def __init__(self, commander: "Commander"):
        self.c = commander

    def enter(self, now_us: int) -> Result:
        return ACCEPTED

    def update(self, now_us: int, dt_s: float) -> None:
        pass

    def exit(self, now_us: int) -> None:
        pass

    def landed_phase(self) -> int | None:
        return None

    def estimator_reset(self, dpos, dyaw: float) -> None:
        """The estimate jumped by `dpos` onto a new measurement (the flight core has moved the
        published setpoint): move the mode's own local targets with it (PX4's flight tasks apply
        the reset deltas)."""

    def speed_changed(self, now_us: int) -> None:
        """DO_CHANGE_SPEED while active: an auto mode flies its current setpoint at the new cruise
        speed at once (PX4's navigator republishes the triplet with the new cruising speed)."""
        t = self.c.core.bus.trajectory_setpoint
        if self.flies_at_cruise and t is not None and t.limits is not None:
            self.c.core.set_trajectory_setpoint(t._replace(limits=auto_limits(self.c)))


def moved(p, dpos) -> tuple:
    """A local point (or its first len(p) axes) moved by an estimator reset."""
    return tuple(a + d for a, d in zip(p, dpos))


def position_setpoint(now_us: int, pos_ned_m, yaw_rad: float, limits, vel_ned_m_s=(0.0, 0.0, 0.0),
                      acc_ned_m_s2=(math.nan,) * 3, yaw_rate_rad_s: float = math.nan) -> TrajectorySetpoint:
    return TrajectorySetpoint(now_us, tuple(pos_ned_m), tuple(vel_ned_m_s), tuple(acc_ned_m_s2), yaw_rad,
                              yaw_rate_rad_s, limits)


def auto_limits(c: "Commander", speed_xy_m_s: float = 0.0, speed_up_m_s: float = 0.0,
                speed_down_m_s: float = 0.0):
    """The auto limits at this horizontal speed (0: the commander's cruise speed, DO_CHANGE_SPEED's
    or MPC_XY_CRUISE)."""
    return motion_limits(c.params, "auto", speed_xy_m_s or c.cruise_m_s, speed_up_m_s, speed_down_m_s)


def braking_point(pos_ned_m, vel_ned_m_s, acc_xy_m_s2: float, acc_z_m_s2: float) -> tuple[float, float, float]:
    """Where a vehicle at `pos` moving at `vel` comes to rest braking at the given accelerations
    (PX4's loiter point "with braking", so a hold does not fly back to where it was entered)."""
    vx, vy, vz = vel_ned_m_s
    vxy = math.hypot(vx, vy)
    k = 0.5 * vxy / acc_xy_m_s2 if acc_xy_m_s2 > 0 else 0.0
    kz = 0.5 * abs(vz) / acc_z_m_s2 if acc_z_m_s2 > 0 else 0.0
    return (pos_ned_m[0] + vx * k, pos_ned_m[1] + vy * k, pos_ned_m[2] + vz * kz)
