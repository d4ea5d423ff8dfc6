"""Parameters: every gain, limit and rate of the autopilot, declared once with PX4-style metadata.

A declaration carries the name (upper case, module prefix, at most 16 characters: the MAVLink
param_id limit), type (float or int32, the two PX4 uses), unit, range and description. Module
shells read values once when they are configured, never inside a control law.

Presets: `paper` is the seed paper's printed gains with only the conventions they need (those are
the declared defaults); `tuned` is this project's gains for the `realistic` vehicle.

A gain whose sign the convention fixes has a range that excludes the other sign (POS_X_P >= 0,
POS_Y_P <= 0, ATT_Y_P <= 0, every gain inside the series brackets >= 0): the flipped sign makes the
loop diverge (tests/autopilot/test_core.py flies it), so no PARAM_SET, parameter file or scenario
can set it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterator, Literal

ParamType = Literal["float", "int32"]


@dataclass(frozen=True)
class ParamDef:
    name: str
    type: ParamType
    default: float
    unit: str
    min: float
    max: float
    description: str
    group: str = ""

    def __post_init__(self) -> None:
        if not (0 < len(self.name) <= 16) or self.name.upper() != self.name:
            raise ValueError(f"bad parameter name {self.name!r}: upper case, 1..16 characters")
        if not (self.min <= self.default <= self.max):
            raise ValueError(f"{self.name}: default {self.default} outside [{self.min}, {self.max}]")


def _f(name, default, unit, lo, hi, desc, group):
    return ParamDef(name, "float", float(default), unit, float(lo), float(hi), desc, group)


def _i(name, default, unit, lo, hi, desc, group):
    return ParamDef(name, "int32", int(default), unit, int(lo), int(hi), desc, group)


PARAM_DEFS: tuple[ParamDef, ...] = (
    # Scheduler: declared loop rates, driven by sensor timestamps (ARCHITECTURE.md).
    _i("SCH_JNT_HZ", 500, "Hz", 10, 2000, "Joint loop rate (eq. 19)", "scheduler"),
    _i("SCH_ATT_HZ", 250, "Hz", 10, 2000, "Attitude loop and mixer rate (eqs. 15, 16)", "scheduler"),
    _i("SCH_EST_HZ", 250, "Hz", 10, 2000, "Estimator update rate", "scheduler"),
    _i("SCH_POS_HZ", 50, "Hz", 1, 500, "Position loop rate (eqs. 17, 18)", "scheduler"),
    _i("SCH_CLIK_HZ", 50, "Hz", 1, 500, "Closed-loop inverse kinematics rate (eq. 14)", "scheduler"),
    # Airframe geometry and mass, used by the mixer, CLIK and the feed-forward terms.
    _f("VEH_MASS_KG", 2.11, "kg", 0.1, 20, "Total vehicle mass, quadrotor plus arm", "airframe"),
    _f("CA_ROT_ARM_M", 0.21, "m", 0.05, 1.0, "Rotor distance from the centre (quad X)", "airframe"),
    _f("CA_ROT_KM", 0.016, "m", 0.0, 0.2, "Rotor drag torque per unit thrust", "airframe"),
    _f("CA_ROT_TMAX_N", 10.35, "N", 0.5, 100, "Maximum thrust of one rotor (command 1.0)", "airframe"),
    _f("AM_BASE_Z_M", 0.1184, "m", 0.0, 1.0, "Joint 1 below the quadrotor centre of mass", "arm"),
    _f("AM_L1_M", 0.14, "m", 0.01, 1.0, "Link 1 length, joint 1 to joint 2", "arm"),
    _f("AM_L2_M", 0.13587, "m", 0.01, 1.0, "Link 2 length, joint 2 to end-effector", "arm"),
    _f("AM_L1_KG", 0.045, "kg", 0.0, 2.0, "Link 1 mass", "arm"),
    _f("AM_L2_KG", 0.035, "kg", 0.0, 2.0, "Link 2 mass (plus payload)", "arm"),
    _f("AM_L1_COM_M", 0.07, "m", 0.0, 1.0, "Link 1 centre of mass from joint 1", "arm"),
    _f("AM_L2_COM_M", 0.067935, "m", 0.0, 1.0, "Link 2 centre of mass from joint 2", "arm"),
    _f("AM_TAU_MAX_NM", 2.5, "N m", 0.01, 50, "Servo torque limit (HIL channel scale)", "arm"),
    _f("AM_STOW_Q1", 0.0, "rad", -2.0, 2.0, "Joint 1 angle held from arming until an EE task", "arm"),
    _f("AM_STOW_Q2", 0.0, "rad", -2.0, 2.0, "Joint 2 angle held from arming until an EE task", "arm"),
    _f("AM_Q_RATE", 1.0, "rad/s", 0.05, 10, "Peak joint speed of stow / joint-target motions", "arm"),
    _f("AM_SERVO_ERR", 0.3, "rad", 0.01, 3.14, "A joint this far from its reference for 0.5 s: servo failure", "arm"),
    _f("AM_Q_MIN_RAD", -2.0, "rad", -3.14, 0.0, "Joint angle lower limit", "arm"),
    _f("AM_Q_MAX_RAD", 2.0, "rad", 0.0, 3.14, "Joint angle upper limit", "arm"),
    # Attitude loop, eq. (15) roll/pitch PD and eq. (16) yaw PID, series form.
    _f("ATT_RP_P", 5.0, "N m/rad", 0.0, 100, "Roll/pitch gain Kp of U = Kp (e - Kd w)", "attitude"),
    _f("ATT_RP_D", 5.0, "s", 0.0, 100, "Roll/pitch rate gain Kd (inside the bracket)", "attitude"),
    _f("ATT_Y_P", -3.0, "N m/rad", -100, 0, "Yaw gain Kp (<= 0: tau_z = -U_yaw; > 0 diverges)", "attitude"),
    _f("ATT_Y_I", 0.001, "1/s", 0.0, 100, "Yaw integral gain Ki (inside the bracket)", "attitude"),
    _f("ATT_Y_D", 0.01, "s", 0.0, 100, "Yaw rate gain Kd (inside the bracket)", "attitude"),
    _f("ATT_Y_I_LIM", 0.5, "rad s", 0.0, 100, "Yaw integrator clamp", "attitude"),
    _i("ATT_ARM_FF", 0, "", 0, 1, "Feed-forward of the arm's gravity moment on the body", "attitude"),
    # Position loop, eqs. (17) and (18), series form, output read as an acceleration.
    _f("POS_X_P", 10.0, "1/s^2", 0, 100, "x (forward) gain Kp -> pitch demand (>= 0; < 0 diverges)", "position"),
    _f("POS_Y_P", -10.0, "1/s^2", -100, 0, "y (left) gain Kp -> roll demand (<= 0; > 0 diverges)", "position"),
    _f("POS_XY_I", 0.1, "1/s", 0.0, 10, "Horizontal integral gain Ki (inside the bracket)", "position"),
    _f("POS_XY_D", 7.0, "s", 0.0, 100, "Horizontal velocity gain Kd (inside the bracket)", "position"),
    _f("POS_XY_DD", 1.0, "s^2", 0.0, 100, "Horizontal acceleration gain Kdd (inside the bracket)", "position"),
    _f("POS_Z_P", 10.0, "1/s^2", 0.0, 100, "Height gain Kp", "position"),
    _f("POS_Z_I", 0.1, "1/s", 0.0, 10, "Height integral gain Ki", "position"),
    _f("POS_Z_D", 5.0, "s", 0.0, 100, "Height velocity gain Kd", "position"),
    _f("POS_Z_DD", 1.0, "s^2", 0.0, 100, "Height acceleration gain Kdd (solved implicitly)", "position"),
    _f("POS_VEL_FF", 0.0, "", 0.0, 1.0, "Velocity feed-forward of body-position paths (0 = paper)", "position"),
    _f("POS_ACC_FF", 0.0, "", 0.0, 1.0, "Acceleration feed-forward of the shaped body reference (0 = paper)",
       "position"),
    _f("POS_I_WIN_M", 0.0, "m", 0.0, 10, "Integrate only within this error (0 = always)", "position"),
    _f("POS_I_VREF", 0.0, "m/s", 0.0, 10, "Integrate only while the reference is slower (0 = always)", "position"),
    _f("POS_I_LIM", 5.0, "m s", 0.0, 100, "Integrator clamp per axis", "position"),
    _f("MPC_TILTMAX_AIR", 45.0, "deg", 5.0, 80, "Tilt limit (on the tilt angle) of every setpoint", "position"),
    _f("MOT_IDLE", 0.05, "", 0.0, 0.3, "Rotor command while armed on the ground", "airframe"),
    # Joint loop, eq. (19).
    _f("JNT_KP", 1.0, "", 0.0, 100, "Joint outer gain Kp of U = Kp (Kp1 e - Kd qd)", "joint"),
    _f("JNT_KP1", 50.0, "N m/rad", 0.0, 1000, "Joint angle gain Kp1", "joint"),
    _f("JNT_KD", 0.1, "N m s/rad", 0.0, 100, "Joint rate gain Kd", "joint"),
    _i("JNT_GFF", 0, "", 0, 1, "Joint gravity feed-forward (0 = paper)", "joint"),
    # CLIK, eq. (14).
    _f("CLIK_K_POS", 1.0, "1/s", 0.0, 100, "CLIK gain on the end-effector position error", "clik"),
    _f("CLIK_K_ATT", 1.0, "1/s", 0.0, 100, "CLIK gain on the end-effector attitude error", "clik"),
    _f("CLIK_PINV_TOL", 1e-6, "", 1e-12, 0.1, "Pseudo-inverse cut-off, relative to the largest singular value", "clik"),
    _f("CLIK_SPEED_MAX", 0.0, "m/s", 0.0, 10, "End-effector path speed limit (0 = step target)", "clik"),
    _f("CLIK_VEL_FF", 0.0, "", 0.0, 1.0, "Position loop feed-forward of the CLIK rate (0 = paper)", "clik"),
    # Setpoint shaping and limits (autopilot.control.shaping, autopilot.limits): PX4's names and defaults.
    _f("MPC_XY_VEL_MAX", 12.0, "m/s", 0.5, 20, "Maximum horizontal speed (offboard; caps all modes)", "shaping"),
    _f("MPC_Z_VEL_MAX_UP", 3.0, "m/s", 0.5, 8, "Maximum climb rate (offboard, manual; caps all modes)", "shaping"),
    _f("MPC_Z_VEL_MAX_DN", 1.5, "m/s", 0.5, 4, "Maximum descent rate (offboard, manual; caps all modes)", "shaping"),
    _f("MPC_XY_CRUISE", 5.0, "m/s", 0.1, 20, "Horizontal speed in auto modes and missions", "shaping"),
    _f("MPC_Z_V_AUTO_UP", 3.0, "m/s", 0.5, 8, "Climb rate in auto modes", "shaping"),
    _f("MPC_Z_V_AUTO_DN", 1.5, "m/s", 0.5, 4, "Descent rate in auto modes", "shaping"),
    _f("MPC_ACC_HOR", 3.0, "m/s^2", 0.5, 15, "Horizontal acceleration in auto and position modes", "shaping"),
    _f("MPC_ACC_HOR_MAX", 5.0, "m/s^2", 0.5, 15, "Horizontal acceleration of offboard setpoints", "shaping"),
    _f("MPC_ACC_UP_MAX", 4.0, "m/s^2", 0.5, 15, "Upward acceleration", "shaping"),
    _f("MPC_ACC_DOWN_MAX", 3.0, "m/s^2", 0.5, 15, "Downward acceleration", "shaping"),
    _f("MPC_JERK_AUTO", 4.0, "m/s^3", 0.5, 80, "Jerk limit in auto modes", "shaping"),
    _f("MPC_JERK_MAX", 8.0, "m/s^3", 0.5, 500, "Jerk limit in position mode and offboard", "shaping"),
    _f("MPC_YAWRAUTO_MAX", 60.0, "deg/s", 5, 360, "Yaw rate in auto modes", "shaping"),
    _f("MPC_YAWRAUTO_ACC", 20.0, "deg/s^2", 5, 360, "Yaw acceleration in auto modes", "shaping"),
    _f("MC_YAWRATE_MAX", 90.0, "deg/s", 5, 1800,
       "Yaw rate of offboard setpoints (PX4: 200; the paper's attitude law reads body rates as Euler rates)",
       "shaping"),
    _f("MC_YAW_ACC_MAX", 90.0, "deg/s^2", 5, 1000,
       "Yaw acceleration of offboard and manual setpoints (not PX4: the Pelican's yaw authority is small)",
       "shaping"),
    _f("MC_ROLLRATE_MAX", 220.0, "deg/s", 5, 1800, "Roll rate of attitude and body-rate setpoints", "shaping"),
    _f("MC_PITCHRATE_MAX", 220.0, "deg/s", 5, 1800, "Pitch rate of attitude and body-rate setpoints", "shaping"),
    _f("MC_RP_ACC_MAX", 720.0, "deg/s^2", 10, 20000,
       "Roll/pitch acceleration of attitude setpoints (not PX4: keeps the rotors off their limits)", "shaping"),
    _f("MPC_THR_MIN", 0.25, "", 0.05, 0.5,
       "Minimum collective thrust (PX4: 0.12; the Pelican's rotors need 0.25 to keep roll/pitch/yaw authority)",
       "shaping"),
    _f("MPC_THR_MAX", 0.75, "", 0.5, 1.0,
       "Maximum collective thrust (PX4: 1; 0.75 keeps torque room, still 4.9 m/s^2 up and hover at 45 deg)",
       "shaping"),
    _f("MPC_THR_HOVER", 0.5, "", 0.1, 0.8, "Hover thrust (the stabilized mode's throttle centre)", "shaping"),
    _f("MPC_MANTHR_MIN", 0.08, "", 0.0, 1.0, "Minimum thrust of the stabilized mode's throttle", "shaping"),
    _f("MPC_VEL_MANUAL", 10.0, "m/s", 0.5, 20, "Horizontal speed at full stick in position mode", "shaping"),
    _f("MPC_MAN_TILT_MAX", 35.0, "deg", 1, 80,
       "Tilt at full stick (altitude, stabilized) and the limit of attitude setpoints", "shaping"),
    _f("MPC_MAN_Y_MAX", 150.0, "deg/s", 0, 400, "Yaw rate at full stick", "shaping"),
    _f("MPC_HOLD_DZ", 0.1, "", 0.0, 1.0, "Stick deadzone", "shaping"),
    _f("MPC_XY_MAN_EXPO", 0.6, "", 0.0, 1.0, "Horizontal stick expo", "shaping"),
    _f("MPC_Z_MAN_EXPO", 0.6, "", 0.0, 1.0, "Throttle stick expo", "shaping"),
    _f("MPC_YAW_EXPO", 0.6, "", 0.0, 1.0, "Yaw stick expo", "shaping"),
    # Commander and navigator (PX4 names and defaults unless said; RTL and the takeoff altitude are a lab's).
    _i("MAV_SYS_ID", 1, "", 1, 250, "MAVLink system id (instance + 1 in SITL)", "commander"),
    _i("SYS_AUTOSTART", 4001, "", 0, 9999999, "Airframe id reported to ground stations (4001 = quad X)", "commander"),
    _f("MIS_TAKEOFF_ALT", 2.0, "m", 0.3, 20,
       "Takeoff altitude above home, and the lowest one (PX4: 2.5; 2 m is the paper's hover)", "commander"),
    _f("MPC_TKO_SPEED", 1.5, "m/s", 0.1, 5, "Takeoff climb speed", "commander"),
    _f("MPC_LAND_SPEED", 0.7, "m/s", 0.1, 3, "Landing descent speed (below MPC_LAND_ALT2)", "commander"),
    _f("MPC_LAND_ALT1", 10.0, "m", 0.0, 122, "Below this height the descent slows towards MPC_LAND_SPEED",
       "commander"),
    _f("MPC_LAND_ALT2", 5.0, "m", 0.0, 122, "Below this height the descent is MPC_LAND_SPEED", "commander"),
    _f("NAV_ACC_RAD", 10.0, "m", 0.02, 200, "Waypoint acceptance radius (horizontal)", "commander"),
    _f("NAV_MC_ALT_RAD", 0.8, "m", 0.02, 10, "Waypoint and takeoff acceptance (vertical)", "commander"),
    _f("EE_ACC_RAD", 0.01, "m", 0.0005, 1, "End-effector waypoint acceptance radius", "commander"),
    _f("RTL_RETURN_ALT", 3.0, "m", 0.5, 100, "Return altitude above home (PX4: 60 m outdoors)", "commander"),
    _f("MC_ORBIT_RAD_MAX", 1000.0, "m", 1, 10000, "Largest orbit radius", "commander"),
    _f("COM_DISARM_LAND", 2.0, "s", -1, 20, "Disarm this long after landing (-1 = never)", "commander"),
    _f("COM_DISARM_PRFLT", 10.0, "s", -1, 20, "Disarm this long after arming without a takeoff (-1 = never)",
       "commander"),
    _f("COM_DL_LOSS_T", 10.0, "s", 5, 300, "Ground-link loss timeout", "commander"),
    _i("NAV_DLL_ACT", 0, "", 0, 6, "Ground-link loss action: 0 off, 1 hold, 2 return, 3 land, 5/6 disarm", "commander"),
    _f("COM_RC_LOSS_T", 0.5, "s", 0, 35, "Manual control (MANUAL_CONTROL) loss timeout", "commander"),
    _i("NAV_RCL_ACT", 2, "", 0, 6, "Manual control loss action: 0 off, 1 hold, 2 return, 3 land, 5/6 disarm",
       "commander"),
    _i("COM_RCL_EXCEPT", 0, "", 0, 7, "Modes exempt from manual control loss: bit 0 mission, 1 hold, 2 offboard",
       "commander"),
    _f("COM_FAIL_ACT_T", 5.0, "s", 0.0, 25,
       "Failsafe delay: hold this long before a failsafe return or landing (0 = act at once)", "commander"),
    _f("COM_OF_LOSS_T", 1.0, "s", 0.1, 60, "Offboard setpoint loss timeout", "commander"),
    _i("COM_OBL_RC_ACT", 0, "", 0, 7, "Offboard loss action: 0/5 hold, 3 return, 4 land, 6/7 disarm", "commander"),
    _i("GF_ACTION", 2, "", 0, 5, "Geofence breach: 0 none, 1 warning, 2 hold, 3 return, 4 terminate, 5 land",
       "commander"),
    _f("GF_MAX_HOR_DIST", 0.0, "m", 0, 10000, "Geofence: max horizontal distance from home (0 = off)", "commander"),
    _f("GF_MAX_VER_DIST", 0.0, "m", 0, 10000, "Geofence: max altitude above home (0 = off)", "commander"),
    _i("GF_PREDICT", 0, "", 0, 1, "Geofence: act on the predicted stopping point, not the position", "commander"),
    _f("COM_POS_FS_EPH", 5.0, "m", 0.0, 1000, "Horizontal accuracy beyond which the position is invalid", "commander"),
    # Pre-arm estimator checks (PX4's COM_ARM_EKF_*: the largest low-passed innovation test ratio allowed
    # before arming; COM_ARM_EKF_AB here in m/s^2 at rest, PX4's is the delta-velocity bias per EKF step).
    _f("COM_ARM_EKF_POS", 0.5, "", 0.1, 1.0, "Pre-arm: horizontal position innovation test ratio limit", "commander"),
    _f("COM_ARM_EKF_VEL", 0.5, "", 0.1, 1.0, "Pre-arm: velocity innovation test ratio limit", "commander"),
    _f("COM_ARM_EKF_HGT", 1.0, "", 0.1, 1.0, "Pre-arm: height innovation test ratio limit", "commander"),
    _f("COM_ARM_EKF_YAW", 0.5, "", 0.1, 1.0, "Pre-arm: heading innovation test ratio limit", "commander"),
    _f("COM_ARM_EKF_AB", 0.4, "m/s^2", 0.01, 5.0, "Pre-arm: accelerometer bias (specific force vs gravity at rest)",
       "commander"),
    _i("COM_ACT_FAIL_ACT", 0, "", 0, 4, "Actuator failure (arm servo, motor): 0 warning, 1 hold, 2 land, 3 return, 4 terminate",
       "commander"),
    # Battery failsafe (PX4's thresholds and action) and the simulated pack (PX4's SITL battery simulator)
    _i("COM_LOW_BAT_ACT", 0, "", 0, 3, "Battery failsafe: 0 warning, 2 land, 3 return at critical, land at emergency",
       "commander"),
    _f("BAT_LOW_THR", 0.15, "", 0.12, 0.5, "Battery low: a warning below this share", "commander"),
    _f("BAT_CRIT_THR", 0.07, "", 0.05, 0.25, "Battery critical: COM_LOW_BAT_ACT below this share; no arming", "commander"),
    _f("BAT_EMERGEN_THR", 0.05, "", 0.03, 0.1, "Battery emergency: land (COM_LOW_BAT_ACT 3) below this share",
       "commander"),
    _f("SIM_BAT_DRAIN", 1200.0, "s", 1.0, 86400, "Simulated battery: time to drain it fully from boot", "commander"),
    _f("SIM_BAT_MIN_PCT", 50.0, "%", 0.0, 100, "Simulated battery: it drains no lower than this (PX4 SITL's)",
       "commander"),
    _f("FD_FAIL_R", 60.0, "deg", 0, 180, "Failure detector: roll beyond this disarms (0 = off)", "commander"),
    _f("FD_FAIL_P", 60.0, "deg", 0, 180, "Failure detector: pitch beyond this disarms (0 = off)", "commander"),
    _f("LNDMC_TRIG_TIME", 1.0, "s", 0.1, 10, "Land detector: still with low thrust this long", "commander"),
    _f("LNDMC_Z_VEL_MAX", 0.1, "m/s", 0.01, 2, "Land detector: vertical speed below this is still", "commander"),
    _f("LNDMC_XY_VEL_MAX", 0.3, "m/s", 0.01, 5, "Land detector: horizontal speed below this is still",
       "commander"),
    _f("LNDMC_LOW_T_THR", 0.75, "", 0.1, 0.95, "Land detector: thrust below this share of hover is low",
       "commander"),
    _f("FLW_TGT_HT", 8.0, "m", 1.0, 100, "Follow target: height (above home, or above the target)", "commander"),
    _f("FLW_TGT_DST", 8.0, "m", 1.0, 100, "Follow target: horizontal distance from the target", "commander"),
    _f("FLW_TGT_FA", 180.0, "deg", -180, 180, "Follow target: angle from the target's course (180 behind)",
       "commander"),
    _f("FLW_TGT_RS", 0.1, "", 0.0, 1.0, "Follow target: smoothing of the target position (0 = none)",
       "commander"),
    _i("FLW_TGT_ALT_M", 0, "", 0, 2, "Follow target altitude: 0 above home, 1 terrain (as 0), 2 above target",
       "commander"),
    _f("FLW_TGT_MAX_VEL", 5.0, "m/s", 0.0, 20, "Follow target: maximum horizontal speed", "commander"),
    _f("FLW_TGT_MIN_ALT", 1.0, "m", 0.3, 50, "Follow target: never lower than this above home", "commander"),
    _f("FLW_TGT_TIMEOUT", 5.0, "s", 0.5, 60, "Follow target: hold when no target came this long", "commander"),
    _f("EE_MIN_ALT", 0.05, "m", 0.0, 5, "End-effector targets must be this high above home", "commander"),
    # Estimator.
    _i("EST_AID", 0, "", 0, 1, "Aiding source: 0 motion capture, 1 GPS + barometer + magnetometer", "estimator"),
    _f("EST_GYR_NOISE", 0.00015, "rad/s/rtHz", 1e-5, 1, "Gyro noise density (attitude filter)", "estimator"),
    _f("EST_GB_RW", 1e-5, "rad/s^2/rtHz", 1e-7, 1, "Gyro bias random walk (attitude filter)", "estimator"),
    _f("EST_GB_INIT", 0.01, "rad/s", 1e-5, 1, "Initial gyro bias uncertainty", "estimator"),
    _f("EST_MOCAP_ATT", 0.0087, "rad", 1e-5, 1, "Motion-capture attitude noise", "estimator"),
    _f("EST_GRAV_NOISE", 0.05, "rad", 1e-4, 10, "Tilt/heading observation noise without mocap", "estimator"),
    _f("EST_ACC_NOISE", 0.35, "m/s^2", 0.001, 10, "Accelerometer process noise (position filter)", "estimator"),
    _f("EST_MOCAP_NOISE", 0.001, "m", 1e-5, 1, "Motion-capture position noise", "estimator"),
    _f("EST_GPS_NOISE", 0.5, "m", 0.01, 100, "GPS position noise", "estimator"),
    _f("EST_GPSV_NOISE", 0.1, "m/s", 0.001, 10, "GPS velocity noise", "estimator"),
    _f("EST_ACC_LP_HZ", 10.0, "Hz", 0.0, 100, "Low-pass on the published acceleration (0 = none)", "estimator"),
    _f("EST_BARO_NOISE", 0.3, "m", 0.01, 100, "Barometer altitude noise", "estimator"),
    # Innovation gates (PX4's EKF2_*_GATE defaults), in standard deviations: a sample whose test
    # ratio is above 1 is outside its gate and not fused (autopilot/estimation/aiding.py).
    _f("EST_EVP_GATE", 5.0, "SD", 1.0, 10, "Motion-capture position innovation gate", "estimator"),
    _f("EST_EVA_GATE", 5.0, "SD", 1.0, 10, "Motion-capture attitude innovation gate", "estimator"),
    _f("EST_GPS_P_GATE", 5.0, "SD", 1.0, 10, "GPS position innovation gate", "estimator"),
    _f("EST_GPS_V_GATE", 5.0, "SD", 1.0, 10, "GPS velocity innovation gate", "estimator"),
    _f("EST_BARO_GATE", 5.0, "SD", 1.0, 10, "Barometer height innovation gate", "estimator"),
    _f("EST_HDG_GATE", 3.0, "SD", 1.0, 10, "Gravity / magnetometer attitude innovation gate", "estimator"),
    _f("EST_NOAID_TOUT", 5.0, "s", 0.5, 10, "Dead reckoning this long makes the position invalid (EKF2_NOAID_TOUT)",
       "estimator"),
    # Failure injection (PX4's SYS_FAILURE_EN): MAV_CMD_INJECT_FAILURE is refused while it is 0.
    _i("SYS_FAILURE_EN", 0, "", 0, 1, "Enable failure injection (MAV_CMD_INJECT_FAILURE)", "commander"),
)

DEFS_BY_NAME: dict[str, ParamDef] = {d.name: d for d in PARAM_DEFS}

# The `tuned` preset: gains for the realistic Pelican (inertia diag(0.0347, 0.0458, 0.0805) kg m^2,
# 20 ms rotor lag). Why each value (README "Results" has the measured effect):
# - attitude: P = I wn^2 with wn ~ 12.5 rad/s on Ixx, D = 2 zeta / wn with zeta ~ 0.7, below the
#   rotor-lag pole at 50 rad/s; yaw likewise on Izz (tau_z = -U_yaw, so Kp < 0 as in the paper).
# - feed-forward of the arm's gravity moment (attitude) and of joint gravity (joints) remove the
#   trim the paper leaves to the integrators and the joint sag behind its 2.5e-3 rad floor.
# - position: horizontal wn ~ 2.4 rad/s, zeta ~ 0.7; height stiffer (wn ~ 3.7 rad/s, zeta ~ 0.9)
#   with a slower integrator; Kdd off (the fast attitude loop makes it unnecessary); the
#   integrators run only while the reference is at rest (< 1 cm/s), so they do not wind up during
#   an approach but still remove a steady disturbance (wind, payload) however large its error.
#   Full velocity feed-forward on body-position paths (takeoff, reposition, missions), a quarter
#   of the CLIK rate in end-effector mode: feeding the whole CLIK rate forward overshot 0.3 m EE
#   steps by 85 mm (the rate follows the body's tilt through eq. (14), so the feed-forward pushes
#   the body on past the path); none at all leaves a lag behind slowly moving (streamed) targets
#   that the gated integrators then wind up on. 0.25 is what `amv-sim tune tune_estimated` found
#   (0.244); the worst of the ee_steps study (missions/studies: 40
#   directions x 8 seeds, estimated state, stepped from a settled hover) is 6.5 mm. The height
#   integrator at 0.5 wound up on the lag left when a vertical path stopped (25 mm overshoot).
# - CLIK: the target is approached on a minimum-jerk path at <= 0.5 m/s (peak tilt ~2 deg
#   instead of ~22 deg for a step), and K = 3 1/s pulls the reference onto that path.
TUNED: dict[str, float] = {
    "ATT_RP_P": 5.5,
    "ATT_RP_D": 0.11,
    "ATT_Y_P": -2.0,
    "ATT_Y_I": 0.2,
    "ATT_Y_D": 0.25,
    "ATT_ARM_FF": 1,
    "POS_X_P": 6.0,
    "POS_Y_P": -6.0,
    "POS_XY_I": 0.5,
    "POS_XY_D": 0.6,
    "POS_XY_DD": 0.0,
    "POS_Z_P": 14.0,
    "POS_Z_I": 0.2,
    "POS_Z_D": 0.5,
    "POS_Z_DD": 0.0,
    "POS_VEL_FF": 1.0,
    "POS_ACC_FF": 1.0,
    "CLIK_VEL_FF": 0.25,
    "POS_I_VREF": 0.01,
    "JNT_GFF": 1,
    "CLIK_K_POS": 3.0,
    "CLIK_K_ATT": 3.0,
    "CLIK_SPEED_MAX": 0.5,
}

PRESETS: dict[str, dict[str, float]] = {"paper": {}, "tuned": TUNED}


class ParamError(ValueError):
    """A rejected parameter operation; the message says why."""


class ParamStore:
    """Current values, in declaration order (a stable index for the MAVLink PARAM protocol)."""

    def __init__(self, preset: str = "paper", overrides: dict[str, float] | None = None):
        self._values: dict[str, float] = {d.name: d.default for d in PARAM_DEFS}
        self.apply_preset(preset)
        for k, v in (overrides or {}).items():
            self.set(k, v)

    def apply_preset(self, preset: str) -> None:
        try:
            values = PRESETS[preset]
        except KeyError:
            raise ParamError(f"unknown gain preset {preset!r} (choose from {', '.join(PRESETS)})") from None
        for k, v in values.items():
            self.set(k, v)

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def get(self, name: str) -> float:
        if name not in self._values:
            raise ParamError(f"unknown parameter {name!r}")
        return self._values[name]

    def set(self, name: str, value: float) -> float:
        d = DEFS_BY_NAME.get(name)
        if d is None:
            raise ParamError(f"unknown parameter {name!r}")
        v = float(value)
        if not math.isfinite(v):
            raise ParamError(f"{name}: value must be finite, got {value!r}")
        if d.type == "int32":
            if v != int(v):
                raise ParamError(f"{name}: integer parameter, got {value!r}")
            v = int(v)
        if not (d.min <= v <= d.max):
            raise ParamError(f"{name}: {value!r} outside [{d.min:g}, {d.max:g}] {d.unit}".rstrip())
        self._values[name] = v
        return v

    def items(self) -> Iterator[tuple[str, float]]:
        return iter(self._values.items())

    def as_dict(self) -> dict[str, float]:
        return dict(self._values)

    def __len__(self) -> int:
        return len(self._values)
