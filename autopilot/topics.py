"""Typed topics: the only coupling between module shells (latest value per topic, as uORB).

Every topic carries the timestamp of the sample it came from (`time_us`, sensor clock), frames
and units in its field names, and validity where an estimate can be missing.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple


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
    """Where the quadrotor body should go when no end-effector target is active (or no arm).
    `speed_m_s` > 0 flies there on a minimum-jerk path at that peak speed; 0 steps the reference."""

    pos_ned_m: tuple[float, float, float]
    yaw_rad: float = 0.0
    speed_m_s: float = 0.0


class Reference(NamedTuple):
    """CLIK output: references for the position, attitude (yaw) and joint loops."""

    time_us: int
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    yaw_rad: float
    q_rad: tuple[float, float]
    ee_pos_ned_m: tuple[float, float, float]  # end-effector reference x_e,r
    ee_err: tuple[float, ...]  # CLIK error e


class AttitudeSetpoint(NamedTuple):
    time_us: int
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    thrust_n: float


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
    position_target: PositionTarget | None = None
    joint_target: tuple[float, float] | None = None
    attitude_override: tuple[float, float, float, float] | None = None  # roll, pitch, yaw rad, thrust N
    reference: Reference | None = None
    attitude_sp: AttitudeSetpoint | None = None
    torque_frd_nm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotor_cmd: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    joint_tau_nm: tuple[float, float] = (0.0, 0.0)
    saturated: bool = False
    counters: dict[str, int] = field(default_factory=dict)
