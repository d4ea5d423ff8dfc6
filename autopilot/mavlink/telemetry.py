"""Telemetry messages as PX4 sends them, built from the flight core and the commander.

One builder per message id; `DEFAULT_RATES_HZ` holds PX4's default stream rates for the
"onboard" profile (the API link, UDP 14540, lowered from PX4's 100 Hz attitude to keep a Python
process light) and the "normal" profile (the GCS link, UDP 14550), per the MAVSDK/QGC contract.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from mavlink_dialect import mavlink

from autopilot.kinematics import ee_pose, quat_to_euler_zyx, quat_to_rot

M = mavlink

# PX4 capability bits (mavlink_main.cpp send_autopilot_capabilities) minus FTP, which is not served.
CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED | 1024
                | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # reported as PX4 v1.15.0 (official)

# SYS_STATUS sensor bits the vehicle has
SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
           | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | M.MAV_SYS_STATUS_SENSOR_GPS
           | M.MAV_SYS_STATUS_SENSOR_VISION_POSITION | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
           | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
           | M.MAV_SYS_STATUS_SENSOR_BATTERY)
PREARM_CHECK = M.MAV_SYS_STATUS_PREARM_CHECK

DEFAULT_RATES_HZ: dict[str, dict[int, float]] = {
    "onboard": {
        M.MAVLINK_MSG_ID_SYS_STATUS: 5, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5,
        M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 20, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 20,
        M.MAVLINK_MSG_ID_ATTITUDE: 20, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 20,
        M.MAVLINK_MSG_ID_GPS_RAW_INT: 5, M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5, M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
        M.MAVLINK_MSG_ID_ALTITUDE: 10, M.MAVLINK_MSG_ID_VFR_HUD: 10, M.MAVLINK_MSG_ID_ESTIMATOR_STATUS: 1,
        M.MAVLINK_MSG_ID_SYSTEM_TIME: 1, M.MAVLINK_MSG_ID_MISSION_CURRENT: 1,
        M.MAVLINK_MSG_ID_END_EFFECTOR_STATE: 10, M.MAVLINK_MSG_ID_ARM_JOINT_STATE: 10,
    },
    "normal": {
        M.MAVLINK_MSG_ID_SYS_STATUS: 1, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1,
        M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1,
        M.MAVLINK_MSG_ID_ATTITUDE: 15, M.MAVLINK_MSG_ID_GPS_RAW_INT: 1, M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
        M.MAVLINK_MSG_ID_HOME_POSITION: 0.5, M.MAVLINK_MSG_ID_ALTITUDE: 1, M.MAVLINK_MSG_ID_VFR_HUD: 4,
        M.MAVLINK_MSG_ID_ESTIMATOR_STATUS: 0.5, M.MAVLINK_MSG_ID_MISSION_CURRENT: 1,
        M.MAVLINK_MSG_ID_END_EFFECTOR_STATE: 2, M.MAVLINK_MSG_ID_ARM_JOINT_STATE: 2,
    },
}

_NAN3 = [math.nan] * 3


@dataclass
class GpsFix:
    lat_deg: float
    lon_deg: float
    alt_m: float
    vel_ned_m_s: tuple[float, float, float]
    eph_m: float
    epv_m: float
    fix_type: int
    satellites: int


class Telemetry:
    """Builders; `vehicle` is the autopilot process's view: core, commander, navigator, missions."""

    def __init__(self, vehicle):
        self.v = vehicle
        self.builders: dict[int, Callable[[int], object | None]] = {
            M.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat,
            M.MAVLINK_MSG_ID_SYS_STATUS: self.sys_status,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self.extended_sys_state,
            M.MAVLINK_MSG_ID_ATTITUDE: self.attitude,
            M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self.attitude_quaternion,
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self.local_position_ned,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.global_position_int,
            M.MAVLINK_MSG_ID_GPS_RAW_INT: self.gps_raw_int,
            M.MAVLINK_MSG_ID_BATTERY_STATUS: self.battery_status,
            M.MAVLINK_MSG_ID_HOME_POSITION: self.home_position,
            M.MAVLINK_MSG_ID_ALTITUDE: self.altitude,
            M.MAVLINK_MSG_ID_VFR_HUD: self.vfr_hud,
            M.MAVLINK_MSG_ID_ESTIMATOR_STATUS: self.estimator_status,
            M.MAVLINK_MSG_ID_SYSTEM_TIME: self.system_time,
            M.MAVLINK_MSG_ID_MISSION_CURRENT: self.mission_current,
            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.autopilot_version,
            M.MAVLINK_MSG_ID_END_EFFECTOR_STATE: self.end_effector_state,
            M.MAVLINK_MSG_ID_ARM_JOINT_STATE: self.arm_joint_state,
        }

    def build(self, msg_id: int, now_us: int):
        b = self.builders.get(msg_id)
        return b(now_us) if b is not None else None

    def _ms(self, now_us: int) -> int:
        return max(0, (now_us - self.v.boot_us) // 1000) & 0xFFFFFFFF

    # -- identity ----------------------------------------------------------------------------
    def heartbeat(self, now_us: int):
        c = self.v.commander
        return M.MAVLink_heartbeat_message(type=M.MAV_TYPE_QUADROTOR, autopilot=M.MAV_AUTOPILOT_PX4,
                                           base_mode=c.base_mode, custom_mode=c.custom_mode,
                                           system_status=c.system_status, mavlink_version=3)

    def autopilot_version(self, now_us: int):
        sysid = self.v.system_id
        return M.MAVLink_autopilot_version_message(
            capabilities=CAPABILITIES, flight_sw_version=FLIGHT_SW_VERSION, middleware_sw_version=FLIGHT_SW_VERSION,
            os_sw_version=0, board_version=0, flight_custom_version=list(b"amv0.1\0\0"),
            middleware_custom_version=[0] * 8, os_custom_version=[0] * 8, vendor_id=0, product_id=0,
            uid=0x414D56_0000 + sysid, uid2=[0] * 18)

    # -- health ------------------------------------------------------------------------------
    def sys_status(self, now_us: int):
        v = self.v
        healthy = SENSORS if v.core.state_valid else SENSORS & ~(M.MAV_SYS_STATUS_SENSOR_GPS
                                                                  | M.MAV_SYS_STATUS_SENSOR_VISION_POSITION)
        if not v.gps_ok:
            healthy &= ~M.MAV_SYS_STATUS_SENSOR_GPS
        if not v.commander.prearm_problems():
            healthy |= PREARM_CHECK
        bat = v.battery(now_us)
        return M.MAVLink_sys_status_message(
            onboard_control_sensors_present=SENSORS | PREARM_CHECK, onboard_control_sensors_enabled=SENSORS | PREARM_CHECK,
            onboard_control_sensors_health=healthy, load=int(min(1000, v.load_permille)),
            voltage_battery=int(bat[0] * 1000), current_battery=int(bat[1] * 100), battery_remaining=int(bat[2]),
            drop_rate_comm=0, errors_comm=0, errors_count1=0, errors_count2=0, errors_count3=0, errors_count4=0)

    def extended_sys_state(self, now_us: int):
        return M.MAVLink_extended_sys_state_message(vtol_state=M.MAV_VTOL_STATE_UNDEFINED,
                                                    landed_state=self.v.commander.landed_state)

    def battery_status(self, now_us: int):
        volt, amp, pct = self.v.battery(now_us)
        cell = int(volt / 4 * 1000)
        return M.MAVLink_battery_status_message(
            id=0, battery_function=M.MAV_BATTERY_FUNCTION_ALL, type=M.MAV_BATTERY_TYPE_LIPO, temperature=32767,
            voltages=[cell] * 4 + [65535] * 6, current_battery=int(amp * 100), current_consumed=-1,
            energy_consumed=-1, battery_remaining=int(pct), time_remaining=0,
            charge_state=M.MAV_BATTERY_CHARGE_STATE_OK)

    def estimator_status(self, now_us: int):
        ok = self.v.core.state_valid
        flags = (M.ESTIMATOR_ATTITUDE | M.ESTIMATOR_VELOCITY_HORIZ | M.ESTIMATOR_VELOCITY_VERT
                 | M.ESTIMATOR_POS_HORIZ_REL | M.ESTIMATOR_POS_VERT_ABS | M.ESTIMATOR_PRED_POS_HORIZ_REL) if ok else 0
        if ok and self.v.commander.origin is not None:
            flags |= M.ESTIMATOR_POS_HORIZ_ABS | M.ESTIMATOR_PRED_POS_HORIZ_ABS
        return M.MAVLink_estimator_status_message(time_usec=now_us, flags=flags, vel_ratio=0.1, pos_horiz_ratio=0.1,
                                                  pos_vert_ratio=0.1, mag_ratio=0.1, hagl_ratio=0, tas_ratio=0,
                                                  pos_horiz_accuracy=0.01, pos_vert_accuracy=0.01)

    def system_time(self, now_us: int):
        return M.MAVLink_system_time_message(time_unix_usec=self.v.unix_time_us(now_us), time_boot_ms=self._ms(now_us))

    # -- state -------------------------------------------------------------------------------
    def attitude(self, now_us: int):
        st = self.v.core.bus.state
        if st is None:
            return None
        w = st.omega_frd_rad_s
        return M.MAVLink_attitude_message(time_boot_ms=self._ms(now_us), roll=st.roll_rad, pitch=st.pitch_rad,
                                          yaw=st.yaw_rad, rollspeed=w[0], pitchspeed=w[1], yawspeed=w[2])

    def attitude_quaternion(self, now_us: int):
        st = self.v.core.bus.state
        if st is None:
            return None
        w = st.omega_frd_rad_s
        q = st.q_wxyz
        return M.MAVLink_attitude_quaternion_message(time_boot_ms=self._ms(now_us), q1=q[0], q2=q[1], q3=q[2], q4=q[3],
                                                     rollspeed=w[0], pitchspeed=w[1], yawspeed=w[2],
                                                     repr_offset_q=[0.0] * 4)

    def local_position_ned(self, now_us: int):
        st = self.v.core.bus.state
        if st is None:
            return None
        p, v = st.pos_ned_m, st.vel_ned_m_s
        return M.MAVLink_local_position_ned_message(time_boot_ms=self._ms(now_us), x=p[0], y=p[1], z=p[2],
                                                    vx=v[0], vy=v[1], vz=v[2])

    def global_position_int(self, now_us: int):
        st = self.v.core.bus.state
        origin = self.v.commander.origin
        if st is None or origin is None:
            return None
        p, v = st.pos_ned_m, st.vel_ned_m_s
        lat, lon, alt = origin.to_global(*p)
        home = self.v.commander.home or p
        hdg = int(round(math.degrees(st.yaw_rad) * 100)) % 36000
        return M.MAVLink_global_position_int_message(
            time_boot_ms=self._ms(now_us), lat=int(round(lat * 1e7)), lon=int(round(lon * 1e7)),
            alt=int(round(alt * 1000)), relative_alt=int(round((home[2] - p[2]) * 1000)),
            vx=int(round(v[0] * 100)), vy=int(round(v[1] * 100)), vz=int(round(v[2] * 100)), hdg=hdg)

    def gps_raw_int(self, now_us: int):
        g: GpsFix | None = self.v.last_gps
        if g is None:
            return M.MAVLink_gps_raw_int_message(time_usec=now_us, fix_type=M.GPS_FIX_TYPE_NO_FIX, lat=0, lon=0, alt=0,
                                                 eph=65535, epv=65535, vel=65535, cog=65535, satellites_visible=0)
        vn, ve, _ = g.vel_ned_m_s
        speed = math.hypot(vn, ve)
        return M.MAVLink_gps_raw_int_message(
            time_usec=now_us, fix_type=g.fix_type, lat=int(round(g.lat_deg * 1e7)), lon=int(round(g.lon_deg * 1e7)),
            alt=int(round(g.alt_m * 1000)), eph=int(round(g.eph_m * 100)), epv=int(round(g.epv_m * 100)),
            vel=int(round(speed * 100)), cog=int(round(math.degrees(math.atan2(ve, vn)) * 100)) % 36000,
            satellites_visible=g.satellites)

    def home_position(self, now_us: int):
        c = self.v.commander
        if c.home is None or c.origin is None:
            return None
        h = c.home
        lat, lon, alt = c.origin.to_global(*h)
        return M.MAVLink_home_position_message(
            latitude=int(round(lat * 1e7)), longitude=int(round(lon * 1e7)), altitude=int(round(alt * 1000)),
            x=h[0], y=h[1], z=h[2], q=[1.0, 0.0, 0.0, 0.0], approach_x=0.0, approach_y=0.0, approach_z=0.0,
            time_usec=now_us)

    def altitude(self, now_us: int):
        st = self.v.core.bus.state
        c = self.v.commander
        if st is None:
            return None
        home = c.home or st.pos_ned_m
        amsl = c.origin.alt_m - st.pos_ned_m[2] if c.origin is not None else math.nan
        rel = home[2] - st.pos_ned_m[2]
        return M.MAVLink_altitude_message(time_usec=now_us, altitude_monotonic=amsl, altitude_amsl=amsl,
                                          altitude_local=-st.pos_ned_m[2], altitude_relative=rel,
                                          altitude_terrain=math.nan, bottom_clearance=math.nan)

    def vfr_hud(self, now_us: int):
        st = self.v.core.bus.state
        c = self.v.commander
        if st is None:
            return None
        v = st.vel_ned_m_s
        sp = self.v.core.bus.attitude_sp
        throttle = 0 if sp is None or not c.armed else int(min(100, sp.thrust_n / (4 * self.v.params["CA_ROT_TMAX_N"]) * 100))
        amsl = c.origin.alt_m - st.pos_ned_m[2] if c.origin is not None else -st.pos_ned_m[2]
        return M.MAVLink_vfr_hud_message(airspeed=math.hypot(v[0], v[1]), groundspeed=math.hypot(v[0], v[1]),
                                         heading=int(round(math.degrees(st.yaw_rad))) % 360, throttle=throttle,
                                         alt=amsl, climb=-v[2])

    def mission_current(self, now_us: int):
        v = self.v
        n = len(v.missions.items(0))
        return M.MAVLink_mission_current_message(seq=v.missions.current_seq, total=n if n else 65535,
                                                 mission_state=v.navigator.mission_state(),
                                                 mission_mode=1 if v.commander.nav == "MISSION" else 0)

    # -- the arm (dialect) -------------------------------------------------------------------
    def end_effector_state(self, now_us: int):
        core = self.v.core
        st, js = core.bus.state, core.bus.joints
        if st is None or js is None:
            return None
        R = quat_to_rot(st.q_wxyz)
        p, Re = ee_pose(st.pos_ned_m, R, js.q_rad, core.geom)
        q = _rot_to_quat(Re)
        t = core.bus.ee_target
        if t is not None:
            err = math.dist(p.tolist(), t.pos_ned_m)
            ypr = quat_to_euler_zyx(q)
            att_err = math.hypot(_wrap(t.yaw_rad - ypr[0]), t.pitch_rad - ypr[1])
            status = 2 if err <= self.v.params["EE_ACC_RAD"] else 1
            target = list(t.pos_ned_m)
        else:
            err = att_err = math.nan
            status, target = 0, _NAN3
        return M.MAVLink_end_effector_state_message(
            time_usec=now_us, position=p.tolist(), q=list(q), target=target,
            target_yaw=t.yaw_rad if t else math.nan, target_pitch=t.pitch_rad if t else math.nan,
            position_error=err, attitude_error=att_err, status=status)

    def arm_joint_state(self, now_us: int):
        js = self.v.core.bus.joints
        if js is None:
            return None
        tau = self.v.core.bus.joint_tau_nm
        return M.MAVLink_arm_joint_state_message(time_usec=now_us, joint_count=2,
                                                 position=[*js.q_rad, math.nan, math.nan],
                                                 velocity=[*js.qdot_rad_s, math.nan, math.nan],
                                                 effort=[*tau, math.nan, math.nan])


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _rot_to_quat(R) -> tuple[float, float, float, float]:
    tr = R[0][0] + R[1][1] + R[2][2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        return (0.25 * s, (R[2][1] - R[1][2]) / s, (R[0][2] - R[2][0]) / s, (R[1][0] - R[0][1]) / s)
    if R[0][0] > R[1][1] and R[0][0] > R[2][2]:
        s = math.sqrt(1.0 + R[0][0] - R[1][1] - R[2][2]) * 2
        return ((R[2][1] - R[1][2]) / s, 0.25 * s, (R[0][1] + R[1][0]) / s, (R[0][2] + R[2][0]) / s)
    if R[1][1] > R[2][2]:
        s = math.sqrt(1.0 + R[1][1] - R[0][0] - R[2][2]) * 2
        return ((R[0][2] - R[2][0]) / s, (R[0][1] + R[1][0]) / s, 0.25 * s, (R[1][2] + R[2][1]) / s)
    s = math.sqrt(1.0 + R[2][2] - R[0][0] - R[1][1]) * 2
    return ((R[1][0] - R[0][1]) / s, (R[0][2] + R[2][0]) / s, (R[1][2] + R[2][1]) / s, 0.25 * s)

