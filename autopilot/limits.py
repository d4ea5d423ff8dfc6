"""The kinematic limits each kind of flight mode is shaped with, from PX4's MPC_* parameters.

PX4 gives each kind of mode its own limits: the auto modes (mission, goto, RTL, takeoff, land,
orbit) fly at MPC_XY_CRUISE with MPC_ACC_HOR and MPC_JERK_AUTO, the manual position mode at
MPC_VEL_MANUAL with MPC_ACC_HOR and MPC_JERK_MAX, offboard up to MPC_XY_VEL_MAX (its position
controller's limit) with MPC_ACC_HOR_MAX and MPC_JERK_MAX. Vertical: MPC_Z_V_AUTO_UP/DN in the
auto modes, MPC_Z_VEL_MAX_UP/DN otherwise, MPC_ACC_UP_MAX / MPC_ACC_DOWN_MAX. Every speed is
capped by the absolute maxima MPC_XY_VEL_MAX and MPC_Z_VEL_MAX_UP/DN, as PX4 caps them. Yaw:
MPC_YAWRAUTO_MAX / MPC_YAWRAUTO_ACC in the auto modes; MPC_MAN_Y_MAX (manual) or MC_YAWRATE_MAX
(offboard) with MC_YAW_ACC_MAX otherwise (PX4 has no yaw acceleration limit outside the auto
modes; the Pelican's yaw authority is small, about 4 rad/s^2 at hover, and needs one).
"""

from __future__ import annotations

import math

from autopilot.control.shaping import AttitudeLimits
from autopilot.params import ParamStore
from autopilot.topics import MotionLimits

PROFILES = ("auto", "offboard", "manual")


def motion_limits(p: ParamStore, profile: str = "auto", speed_xy_m_s: float = 0.0,
                  speed_up_m_s: float = 0.0, speed_down_m_s: float = 0.0) -> MotionLimits:
    """Limits for `profile`; a speed > 0 replaces that profile's speed, within the absolute maxima
    (PX4's cruising speed: DO_CHANGE_SPEED, a reposition's ground speed, MPC_TKO_SPEED)."""
    vxy_max, vup_max, vdn_max = p["MPC_XY_VEL_MAX"], p["MPC_Z_VEL_MAX_UP"], p["MPC_Z_VEL_MAX_DN"]
    if profile == "auto":
        vxy, vup, vdn = p["MPC_XY_CRUISE"], p["MPC_Z_V_AUTO_UP"], p["MPC_Z_V_AUTO_DN"]
        acc_xy, jerk, yaw_rate = p["MPC_ACC_HOR"], p["MPC_JERK_AUTO"], p["MPC_YAWRAUTO_MAX"]
        yaw_acc = p["MPC_YAWRAUTO_ACC"]
    elif profile == "manual":
        vxy, vup, vdn = p["MPC_VEL_MANUAL"], vup_max, vdn_max
        acc_xy, jerk, yaw_rate = p["MPC_ACC_HOR"], p["MPC_JERK_MAX"], p["MPC_MAN_Y_MAX"]
        yaw_acc = p["MC_YAW_ACC_MAX"]
    elif profile == "offboard":
        vxy, vup, vdn = vxy_max, vup_max, vdn_max
        acc_xy, jerk, yaw_rate = p["MPC_ACC_HOR_MAX"], p["MPC_JERK_MAX"], p["MC_YAWRATE_MAX"]
        yaw_acc = p["MC_YAW_ACC_MAX"]
    else:
        raise ValueError(f"unknown limits profile {profile!r} (choose from {', '.join(PROFILES)})")
    if speed_xy_m_s > 0.0:
        vxy = speed_xy_m_s
    if speed_up_m_s > 0.0:
        vup = speed_up_m_s
    if speed_down_m_s > 0.0:
        vdn = speed_down_m_s
    return MotionLimits(
        vel_xy_m_s=max(min(vxy, vxy_max), 0.05), vel_up_m_s=max(min(vup, vup_max), 0.05),
        vel_down_m_s=max(min(vdn, vdn_max), 0.05), acc_xy_m_s2=acc_xy, acc_up_m_s2=p["MPC_ACC_UP_MAX"],
        acc_down_m_s2=p["MPC_ACC_DOWN_MAX"], jerk_m_s3=jerk, yaw_rate_rad_s=math.radians(yaw_rate),
        yaw_acc_rad_s2=math.radians(yaw_acc))


def attitude_limits(p: ParamStore) -> AttitudeLimits:
    """Attitude and body-rate setpoints (offboard, stabilized): the tilt MPC_MAN_TILT_MAX (PX4's
    limit for the stabilized mode's sticks; PX4 does not limit offboard attitude at all, here it
    stays below MPC_TILTMAX_AIR with room for the attitude loop's overshoot), the roll/pitch
    reference rate (the lower of MC_ROLLRATE_MAX and MC_PITCHRATE_MAX) and acceleration
    MC_RP_ACC_MAX, MPC_THR_MIN..MPC_THR_MAX, MC_YAWRATE_MAX with MC_YAW_ACC_MAX."""
    return AttitudeLimits(
        tilt_rad=math.radians(min(p["MPC_MAN_TILT_MAX"], p["MPC_TILTMAX_AIR"])),
        rate_rad_s=math.radians(min(p["MC_ROLLRATE_MAX"], p["MC_PITCHRATE_MAX"])),
        acc_rad_s2=math.radians(p["MC_RP_ACC_MAX"]), thrust_min=p["MPC_THR_MIN"], thrust_max=p["MPC_THR_MAX"],
        yaw_rate_rad_s=math.radians(p["MC_YAWRATE_MAX"]), yaw_acc_rad_s2=math.radians(p["MC_YAW_ACC_MAX"]))
