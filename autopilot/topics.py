"""Typed topics: the only coupling between module shells (latest value per topic, as uORB).

Every topic carries the timestamp of the sample it came from (`time_us`, sensor clock), frames
and units in its field names, and validity where an estimate can be missing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

NAN3 = (math.nan, math.nan, math.nan)


class VehicleState(NamedTuple):
    """Estimated (or true) state of the quadrotor body B."""

    time_us: int
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    acc_ned_m_s2: tuple[float, float, float]
    q_wxyz: tuple[float, float, float, float]  # body FRD -> NED
    yaw_rad: float
    pitch_rad: float
    roll_rad: float
    omega_frd_rad_s: tuple[float, float, float]


class AttitudeEstimate(NamedTuple):
    """The attitude of body B alone: published once aligned, also without a position estimate."""

    time_us: int
    q_wxyz: tuple[float, float, float, float]  # body FRD -> NED
    yaw_rad: float
    pitch_rad: float
    roll_rad: float
    omega_frd_rad_s: tuple[float, float, float]


class JointState(NamedTuple):
    time_us: int
    q_rad: tuple[float, float]
    qdot_rad_s: tuple[float, float]


class EeTarget(NamedTuple):
    """Where the end-effector should go: position NED, yaw and pitch (roll is not controllable)."""

    pos_ned_m: tuple[float, float, float]
    yaw_rad: float = 0.0
    pitch_rad: float = 0.0


class PositionTarget(NamedTuple):
    """A plain "fly the body there" target (position and yaw), flown with the auto-mode limits
    at `speed_m_s` (0: MPC_XY_CRUISE). `FlightCore.set_position_target` turns it into a
    TrajectorySetpoint."""

    pos_ned_m: tuple[float, float, float]
    yaw_rad: float = 0.0
    speed_m_s: float = 0.0


class MotionLimits(NamedTuple):
    """The kinematic limits a body-mode reference is shaped with (PX4's MPC_* for the mode)."""

    vel_xy_m_s: float
    vel_up_m_s: float
    vel_down_m_s: float
    acc_xy_m_s2: float
    acc_up_m_s2: float
    acc_down_m_s2: float
    jerk_m_s3: float
    yaw_rate_rad_s: float
    yaw_acc_rad_s2: float


class TrajectorySetpoint(NamedTuple):
    """PX4's trajectory_setpoint: what a flight mode wants the body to do. Per axis, NaN means
    "not controlled": position, else velocity, else acceleration (as PX4's PositionControl);
    yaw NaN with a yaw rate flies the rate; both NaN hold the heading. `time_us` is when the
    sample was valid (a streamed setpoint is extrapolated from it with its own velocity and
    acceleration). `limits` are the mode's; the shaping layer (autopilot.control.shaping) turns
    the setpoint into a reference the position loop can fly within them."""

    time_us: int
    pos_ned_m: tuple[float, float, float] = NAN3
    vel_ned_m_s: tuple[float, float, float] = NAN3
    acc_ned_m_s2: tuple[float, float, float] = NAN3
    yaw_rad: float = math.nan
    yaw_rate_rad_s: float = math.nan
    limits: MotionLimits | None = None


class AttitudeTarget(NamedTuple):
    """An attitude (offboard SET_ATTITUDE_TARGET, the stabilized manual mode) or body-rate
    setpoint: the position loop stands aside. Angles NaN with rates finite fly the rates; yaw NaN
    with a yaw rate flies the rate. Thrust is collective, 0..1 of the rotors' maximum."""

    time_us: int
    roll_rad: float = math.nan
    pitch_rad: float = math.nan
    yaw_rad: float = math.nan
    thrust: float = math.nan
    roll_rate_rad_s: float = math.nan
    pitch_rate_rad_s: float = math.nan
    yaw_rate_rad_s: float = math.nan


class Reference(NamedTuple):
    """References for the position, attitude (yaw) and joint loops: CLIK's (end-effector mode)
    or the shaping layer's (body mode, which also gives the acceleration and yaw-rate
    feed-forward; CLIK leaves them zero, as the paper)."""

    time_us: int
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    yaw_rad: float
    q_rad: tuple[float, float]
    ee_pos_ned_m: tuple[float, float, float]  # end-effector reference x_e,r
    ee_err: tuple[float, ...]  # CLIK error e
    acc_ned_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rate_rad_s: float = 0.0
    jerk_ned_m_s3: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # Rate of q_rad on a body-mode joint path (the joint loop, 10x faster, follows it between
    # updates instead of a staircase); None: q_rad holds until the next update (CLIK).
    q_rate_rad_s: tuple[float, float] | None = None


class AttitudeSetpoint(NamedTuple):
    time_us: int
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    thrust_n: float
    # rate feed-forward (shaped attitude and body-rate setpoints; 0 from the position loop's
    # roll and pitch, as the paper)
    roll_rate_rad_s: float = 0.0
    pitch_rate_rad_s: float = 0.0
    yaw_rate_rad_s: float = 0.0


class ActuatorOutputs(NamedTuple):
    time_us: int
    rotor_cmd: tuple[float, float, float, float]  # normalized 0..1, PX4 quad-X order
    joint_tau_nm: tuple[float, float]
    armed: bool
    saturated: bool


@dataclass
class Bus:
    """Latest value of every topic."""

    state: VehicleState | None = None
    joints: JointState | None = None
    ee_target: EeTarget | None = None
    trajectory_setpoint: TrajectorySetpoint | None = None
    joint_target: tuple[float, float] | None = None
    attitude_target: AttitudeTarget | None = None
    level: bool = False  # Descend: level attitude, only the height is controlled (no horizontal position)
    reference: Reference | None = None
    attitude_sp: AttitudeSetpoint | None = None
    torque_frd_nm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotor_cmd: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    joint_tau_nm: tuple[float, float] = (0.0, 0.0)
    saturated: bool = False
    counters: dict[str, int] = field(default_factory=dict)
