"""Telemetry messages as PX4 sends them, built from the flight core and the commander.

One builder per message id (`Telemetry.builders`); which ones go out on a link, and how often, is
`autopilot.mavlink.streams` (PX4's stream tables). A builder returns None when it has nothing to
say (no estimate, no home yet), and the stream then sends nothing, as PX4's do.

Status is reported from what the vehicle actually has (`sys_status`, `estimator_status`): a sensor
is present once its samples have arrived, healthy while they keep coming and pass the checks of
`autopilot.estimation.health`; motion capture is enabled only when it is the configured aid;
ESTIMATOR_STATUS carries the estimator's own flags, accuracies (from its covariance) and test
ratios (from its innovations). ATTITUDE is sent as soon as the attitude is aligned, also before
there is any position estimate.

Integer fields are filled by saturating conversions (`i16`, `i32`, `u16`, ...): a value beyond the
field's range is sent as the range's end, and a value that is not a number as MAVLink's "unknown"
value where the message defines one (UINT16_MAX for a heading, a course, eph / epv or a ground
speed), else 0. A float beyond float32 is sent as +-Inf (`saturate`, for any message, before it is
packed). So a diverged or hostile state is reported as the extreme it is and never stops a link.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from mavlink_dialect import mavlink

from autopilot.estimation.estimator import baro_altitude_m
from autopilot.estimation.filters import rotate_inv
from autopilot.estimation.health import innovation_test_ratio
from autopilot.kinematics import ee_pose, quat_from_euler_zyx, quat_to_euler_zyx, quat_to_rot

M = mavlink

# PX4 capability bits (mavlink_main.cpp send_autopilot_capabilities).
CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_FTP | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED | 1024
                | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # reported as PX4 v1.15.0 (official)

S = M  # SYS_STATUS bits
CONTROL_BITS = (S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                | S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL)
IMU_BITS = S.MAV_SYS_STATUS_SENSOR_3D_GYRO | S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
PREARM_CHECK = M.MAV_SYS_STATUS_PREARM_CHECK
# HIGHRES_IMU.fields_updated groups
HIGHRES_ACCEL_GYRO, HIGHRES_MAG, HIGHRES_BARO = 0x3F, 0x1C0, 0x1A00

_NAN3 = [math.nan] * 3
INT_RANGES = {
    "int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767), "uint16_t": (0, 65535),
    "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
    "uint64_t": (0, 2**64 - 1), "uint8_t_mavlink_version": (0, 255),
}
FLT_MAX = 3.4028234663852886e38
UINT16_UNKNOWN = 65535


def sat_int(x: float, lo: int, hi: int, unknown: int = 0) -> int:
    """x rounded and clamped into [lo, hi]; `unknown` when x is not a number."""
    if x != x:
        return unknown
    if x >= hi:
        return hi
    if x <= lo:
        return lo
    return int(round(x))


def i16(x: float, unknown: int = 0) -> int:
    return sat_int(x, -32768, 32767, unknown)


def i32(x: float, unknown: int = 0) -> int:
    return sat_int(x, -2**31, 2**31 - 1, unknown)


def u16(x: float, unknown: int = UINT16_UNKNOWN) -> int:
    return sat_int(x, 0, 65535, unknown)


def accuracy_u16(x: float, scale: float = 100.0) -> int:
    """An accuracy (eph, epv: >= 0) in 1/scale units; UINT16_MAX when unknown (not a number, negative)."""
    return u16(x * scale) if x >= 0.0 else UINT16_UNKNOWN


def angle_cdeg(rad: float) -> int:
    """A heading or course in centidegrees 0..35999; UINT16_MAX when it is not known."""
    if not math.isfinite(rad):
        return UINT16_UNKNOWN
    return int(round(math.degrees(rad) * 100)) % 36000


def saturate(msg) -> None:
    """Clamp every field of `msg` into what its wire type can carry (in place): integers to their
    range (not a number: 0), finite floats beyond float32 to +-Inf."""
    lengths = dict(zip(msg.ordered_fieldnames, msg.array_lengths))
    for name, ftype in zip(msg.fieldnames, msg.fieldtypes):
        if ftype == "char":
            continue
        v = getattr(msg, name)
        if lengths.get(name):
            setattr(msg, name, [_saturate_value(x, ftype) for x in v])
        else:
            setattr(msg, name, _saturate_value(v, ftype))


def _saturate_value(x, ftype: str):
    if ftype in ("float", "double"):
        try:
            x = float(x)
        except (TypeError, ValueError):
            return math.nan
        if ftype == "float" and math.isfinite(x) and abs(x) > FLT_MAX:
            return math.copysign(math.inf, x)
        return x
    lo, hi = INT_RANGES[ftype]
    try:
        return sat_int(float(x), lo, hi) if not isinstance(x, int) else min(hi, max(lo, x))
    except (TypeError, ValueError):
        return 0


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
            M.MAVLINK_MSG_ID_HIGHRES_IMU: self.highres_imu,
            M.MAVLINK_MSG_ID_SCALED_PRESSURE: self.scaled_pressure,
            M.MAVLINK_MSG_ID_ODOMETRY: self.odometry,
            M.MAVLINK_MSG_ID_ATTITUDE_TARGET: self.attitude_target,
            M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: self.position_target_local_ned,
            M.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT: self.position_target_global_int,
            M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: self.servo_output_raw,
            M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: self.gps_global_origin,
            M.MAVLINK_MSG_ID_TIMESYNC: self.timesync,
            M.MAVLINK_MSG_ID_PING: self.ping,
        }
        self._highres_sent: tuple = (None, None, None)  # sample times of the last HIGHRES_IMU
        self._ping_seq = 0

    def sample(self, msg_id: int):
        """The sample behind an unlimited stream (sent again only when it changes), or None."""
        if msg_id == M.MAVLINK_MSG_ID_GPS_RAW_INT:
            return self.v.last_gps
        return None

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
        core = v.core
        sens = core.sensors
        incidents = core.incidents
        health = core.estimator_health(now_us)
        present = enabled = CONTROL_BITS | S.MAV_SYS_STATUS_AHRS | S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS \
            | S.MAV_SYS_STATUS_SENSOR_BATTERY | PREARM_CHECK
        healthy = CONTROL_BITS | S.MAV_SYS_STATUS_SENSOR_BATTERY
        fresh = core.link_lost is None  # without sensor data no sensor (nor the estimate) is healthy
        if health.attitude_valid and fresh:
            healthy |= S.MAV_SYS_STATUS_AHRS
        failures = getattr(v, "failures", None)
        if failures is None or not any(failures.failed("motor", i) for i in (1, 2, 3, 4)):
            healthy |= S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS  # a stopped motor reports like an ESC offline
        for mon, bits in ((sens.imu, IMU_BITS), (sens.mag, S.MAV_SYS_STATUS_SENSOR_3D_MAG),
                          (sens.baro, S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE)):
            if mon.present:
                present |= bits
                enabled |= bits
                if fresh and mon.healthy(now_us):
                    healthy |= bits
        gps = S.MAV_SYS_STATUS_SENSOR_GPS
        if v.last_gps is not None:  # a receiver is there (any fix); healthy with a fresh, good 3D fix
            present |= gps
            enabled |= gps
            if fresh and v.gps_ok and sens.gps.healthy(now_us):
                healthy |= gps
        vision = S.MAV_SYS_STATUS_SENSOR_VISION_POSITION
        if sens.mocap.present:
            present |= vision
            if health.aid == "mocap":
                enabled |= vision
                if fresh and sens.mocap.healthy(now_us) and health.fusing("ev_pos", now_us):
                    healthy |= vision
        fence = S.MAV_SYS_STATUS_GEOFENCE
        if v.params["GF_MAX_HOR_DIST"] > 0 or v.params["GF_MAX_VER_DIST"] > 0:
            present |= fence
            enabled |= fence
            st = core.bus.state
            if st is None or v.commander.geofence_violation(st.pos_ned_m) is None:
                healthy |= fence  # inside the fence (unhealthy is a breach, as MAVProxy reads it)
        if not v.commander.prearm_problems():
            healthy |= PREARM_CHECK
        bat = v.battery(now_us)
        return M.MAVLink_sys_status_message(
            onboard_control_sensors_present=present, onboard_control_sensors_enabled=enabled,
            onboard_control_sensors_health=healthy & enabled, load=sat_int(min(1000, v.load_permille), 0, 1000),
            voltage_battery=u16(bat[0] * 1000), current_battery=i16(bat[1] * 100, -1),
            battery_remaining=sat_int(bat[2], -1, 100, -1), drop_rate_comm=0,
            errors_comm=u16(sum(lk.codec.bad_frames for lk in getattr(v.ground, "links", ())), 0),
            errors_count1=u16(incidents.rejected_total, 0), errors_count2=u16(incidents.contained_count, 0),
            errors_count3=0, errors_count4=0)

    def extended_sys_state(self, now_us: int):
        return M.MAVLink_extended_sys_state_message(vtol_state=M.MAV_VTOL_STATE_UNDEFINED,
                                                    landed_state=self.v.commander.landed_state)

    def battery_status(self, now_us: int):
        volt, amp, pct = self.v.battery(now_us)
        cell = u16(volt / 4 * 1000)
        return M.MAVLink_battery_status_message(
            id=0, battery_function=M.MAV_BATTERY_FUNCTION_ALL, type=M.MAV_BATTERY_TYPE_LIPO, temperature=32767,
            voltages=[cell] * 4 + [65535] * 6, current_battery=i16(amp * 100, -1), current_consumed=-1,
            energy_consumed=-1, battery_remaining=sat_int(pct, -1, 100, -1), time_remaining=0,
            charge_state=M.MAV_BATTERY_CHARGE_STATE_OK)

    def estimator_status(self, now_us: int):
        """PX4's ESTIMATOR_STATUS: solution flags, accuracies and innovation test ratios."""
        h = self.v.core.estimator_health(now_us)
        origin = self.v.commander.origin is not None
        flags = 0
        if h.attitude_valid:
            flags |= M.ESTIMATOR_ATTITUDE
        if h.velocity_valid:
            flags |= M.ESTIMATOR_VELOCITY_HORIZ | M.ESTIMATOR_VELOCITY_VERT
        if h.position_valid:
            flags |= M.ESTIMATOR_POS_HORIZ_REL | M.ESTIMATOR_PRED_POS_HORIZ_REL
            if origin:
                flags |= M.ESTIMATOR_POS_HORIZ_ABS | M.ESTIMATOR_PRED_POS_HORIZ_ABS
        if h.height_valid:
            flags |= M.ESTIMATOR_POS_VERT_ABS
        if h.attitude_valid and not h.position_valid:
            flags |= M.ESTIMATOR_CONST_POS_MODE
        horiz = vert = 0.0
        for name in ("ev_pos", "gnss_pos"):
            a = h.source(name)
            if a is not None:
                horiz = max(horiz, innovation_test_ratio(a.innovation[:2], a.innovation_variance[:2], a.gate_sd))
                vert = max(vert, innovation_test_ratio(a.innovation[2:], a.innovation_variance[2:], a.gate_sd))
                if name == "gnss_pos" and horiz > 1.0:
                    flags |= M.ESTIMATOR_GPS_GLITCH
        vert = max(vert, h.ratio("baro_hgt"))
        nan0 = (lambda x: x if math.isfinite(x) else 0.0)
        return M.MAVLink_estimator_status_message(
            time_usec=now_us, flags=flags, vel_ratio=h.ratio("gnss_vel"), pos_horiz_ratio=horiz, pos_vert_ratio=vert,
            mag_ratio=h.ratio("grav_mag", "ev_att"), hagl_ratio=0.0, tas_ratio=0.0,
            pos_horiz_accuracy=nan0(h.pos_horiz_accuracy_m), pos_vert_accuracy=nan0(h.pos_vert_accuracy_m))

    def system_time(self, now_us: int):
        return M.MAVLink_system_time_message(time_unix_usec=self.v.unix_time_us(now_us), time_boot_ms=self._ms(now_us))

    # -- state -------------------------------------------------------------------------------
    def _attitude(self):
        """The full state where there is one (it carries the attitude estimate's fields, and
        reading them from it builds nothing), else the attitude-only estimate."""
        core = self.v.core
        st = core.bus.state
        return st if st is not None else core.attitude_estimate()

    def attitude(self, now_us: int):
        st = self._attitude()  # also before a position estimate exists
        if st is None:
            return None
        w = st.omega_frd_rad_s
        return M.MAVLink_attitude_message(time_boot_ms=self._ms(now_us), roll=st.roll_rad, pitch=st.pitch_rad,
                                          yaw=st.yaw_rad, rollspeed=w[0], pitchspeed=w[1], yawspeed=w[2])

    def attitude_quaternion(self, now_us: int):
        st = self._attitude()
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
        if not all(math.isfinite(x) for x in p):
            return None  # no position to report
        lat, lon, alt = origin.to_global(*p)
        home = self.v.commander.home or p
        return M.MAVLink_global_position_int_message(
            time_boot_ms=self._ms(now_us), lat=sat_int(lat * 1e7, -900_000_000, 900_000_000),
            lon=sat_int(lon * 1e7, -1_800_000_000, 1_800_000_000), alt=i32(alt * 1000),
            relative_alt=i32((home[2] - p[2]) * 1000), vx=i16(v[0] * 100), vy=i16(v[1] * 100), vz=i16(v[2] * 100),
            hdg=angle_cdeg(st.yaw_rad))

    def gps_raw_int(self, now_us: int):
        g: GpsFix | None = self.v.last_gps
        if g is None:
            return M.MAVLink_gps_raw_int_message(time_usec=now_us, fix_type=M.GPS_FIX_TYPE_NO_FIX, lat=0, lon=0, alt=0,
                                                 eph=65535, epv=65535, vel=65535, cog=65535, satellites_visible=0)
        vn, ve, _ = g.vel_ned_m_s
        speed = math.hypot(vn, ve)
        return M.MAVLink_gps_raw_int_message(
            time_usec=now_us, fix_type=sat_int(g.fix_type, 0, 255), lat=i32(g.lat_deg * 1e7), lon=i32(g.lon_deg * 1e7),
            alt=i32(g.alt_m * 1000), eph=accuracy_u16(g.eph_m), epv=accuracy_u16(g.epv_m), vel=u16(speed * 100),
            cog=angle_cdeg(math.atan2(ve, vn)) if 0.0 < speed < math.inf else UINT16_UNKNOWN,
            satellites_visible=g.satellites)

    def home_position(self, now_us: int):
        c = self.v.commander
        if c.home is None or c.origin is None:
            return None
        h = c.home
        lat, lon, alt = c.origin.to_global(*h)
        return M.MAVLink_home_position_message(
            latitude=i32(lat * 1e7), longitude=i32(lon * 1e7), altitude=i32(alt * 1000),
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
        throttle = 0 if sp is None or not c.armed else \
            sat_int(sp.thrust_n / (4 * self.v.params["CA_ROT_TMAX_N"]) * 100, 0, 100)
        amsl = c.origin.alt_m - st.pos_ned_m[2] if c.origin is not None else -st.pos_ned_m[2]
        return M.MAVLink_vfr_hud_message(airspeed=math.hypot(v[0], v[1]), groundspeed=math.hypot(v[0], v[1]),
                                         heading=angle_cdeg(st.yaw_rad) // 100 if math.isfinite(st.yaw_rad) else 0,
                                         throttle=throttle,
                                         alt=amsl, climb=-v[2])

    def mission_current(self, now_us: int):
        v = self.v
        n = len(v.missions.items(0))
        return M.MAVLink_mission_current_message(seq=v.missions.current_seq, total=n if n else 65535,
                                                 mission_state=v.navigator.mission_state(),
                                                 mission_mode=1 if v.commander.nav == "MISSION" else 0)

    # -- sensors and estimator outputs (the onboard link's) ---------------------------------
    def highres_imu(self, now_us: int):
        sens = self.v.core.sensors
        imu, mag, baro = sens.imu, sens.mag, sens.baro
        if not imu.present:
            return None
        (acc, gyr) = imu.value
        m = mag.value if mag.present else (math.nan,) * 3
        p, temp = baro.value if baro.present else (math.nan, math.nan)
        last = self._highres_sent
        fields = 0
        for mon, bits, prev in ((imu, HIGHRES_ACCEL_GYRO, last[0]), (mag, HIGHRES_MAG, last[1]),
                                (baro, HIGHRES_BARO, last[2])):
            if mon.present and mon.time_us != prev:
                fields |= bits
        self._highres_sent = (imu.time_us, mag.time_us, baro.time_us)
        return M.MAVLink_highres_imu_message(
            time_usec=imu.time_us, xacc=acc[0], yacc=acc[1], zacc=acc[2], xgyro=gyr[0], ygyro=gyr[1], zgyro=gyr[2],
            xmag=m[0], ymag=m[1], zmag=m[2], abs_pressure=p, diff_pressure=0.0,
            pressure_alt=baro_altitude_m(p) if math.isfinite(p) and p > 0 else math.nan,
            temperature=temp if math.isfinite(temp) else 0.0, fields_updated=fields, id=0)

    def scaled_pressure(self, now_us: int):
        baro = self.v.core.sensors.baro
        if not baro.present:
            return None
        p, temp = baro.value
        return M.MAVLink_scaled_pressure_message(
            time_boot_ms=self._ms(now_us), press_abs=p, press_diff=0.0,
            temperature=i16(temp * 100), temperature_press_diff=0)

    def odometry(self, now_us: int):
        """The estimate as PX4 streams it: position NED, velocity in body FRD, covariance diagonals."""
        core = self.v.core
        st = core.bus.state
        if st is None:
            return None
        h = core.estimator_health(now_us)
        vb = rotate_inv(st.q_wxyz, st.vel_ned_m_s)
        w = st.omega_frd_rad_s
        pose = [math.nan] * 21
        pose[0], pose[6], pose[11] = h.pos_var_ned_m2
        pose[15], pose[18], pose[20] = h.att_var_rad2
        vel = [math.nan] * 21
        vel[0], vel[6], vel[11] = h.vel_var_ned_m2_s2
        p = st.pos_ned_m
        return M.MAVLink_odometry_message(
            time_usec=st.time_us, frame_id=M.MAV_FRAME_LOCAL_NED, child_frame_id=M.MAV_FRAME_BODY_FRD,
            x=p[0], y=p[1], z=p[2], q=list(st.q_wxyz), vx=vb[0], vy=vb[1], vz=vb[2], rollspeed=w[0],
            pitchspeed=w[1], yawspeed=w[2], pose_covariance=pose, velocity_covariance=vel, reset_counter=0,
            estimator_type=M.MAV_ESTIMATOR_TYPE_AUTOPILOT, quality=0)

    def attitude_target(self, now_us: int):
        core = self.v.core
        sp = core.bus.attitude_sp
        rates = core.attitude.rates_setpoint()
        if sp is None or rates is None:
            return None
        return M.MAVLink_attitude_target_message(
            time_boot_ms=self._ms(now_us), type_mask=0, q=list(quat_from_euler_zyx(sp.yaw_rad, sp.pitch_rad, sp.roll_rad)),
            body_roll_rate=rates[0], body_pitch_rate=rates[1], body_yaw_rate=rates[2],
            thrust=sp.thrust_n / (4.0 * self.v.params["CA_ROT_TMAX_N"]))

    POSITION_TARGET_MASK = 0b0000_1001_1100_0000  # accelerations and yaw rate not set

    def position_target_local_ned(self, now_us: int):
        ref = self.v.core.bus.reference
        if ref is None:
            return None
        p, vel = ref.pos_ned_m, ref.vel_ned_m_s
        return M.MAVLink_position_target_local_ned_message(
            time_boot_ms=self._ms(now_us), coordinate_frame=M.MAV_FRAME_LOCAL_NED, type_mask=self.POSITION_TARGET_MASK,
            x=p[0], y=p[1], z=p[2], vx=vel[0], vy=vel[1], vz=vel[2], afx=math.nan, afy=math.nan, afz=math.nan,
            yaw=ref.yaw_rad, yaw_rate=math.nan)

    def position_target_global_int(self, now_us: int):
        ref = self.v.core.bus.reference
        origin = self.v.commander.origin
        if ref is None or origin is None:
            return None
        lat, lon, alt = origin.to_global(*ref.pos_ned_m)
        vel = ref.vel_ned_m_s
        return M.MAVLink_position_target_global_int_message(
            time_boot_ms=self._ms(now_us), coordinate_frame=M.MAV_FRAME_GLOBAL_INT, type_mask=self.POSITION_TARGET_MASK,
            lat_int=i32(lat * 1e7), lon_int=i32(lon * 1e7), alt=alt, vx=vel[0], vy=vel[1], vz=vel[2],
            afx=math.nan, afy=math.nan, afz=math.nan, yaw=ref.yaw_rad, yaw_rate=math.nan)

    def servo_output_raw(self, now_us: int):
        """What went to the plant (after injected failures) as PWM: rotors 0..1 -> 1000..2000 us,
        the arm's torques -1..1 (of AM_TAU_MAX_NM) -> 1000..2000 us, 1500 centred."""
        failures = getattr(self.v, "failures", None)
        sent = failures.sent if failures is not None else None
        if sent is None:
            return None
        t, rotor, tau = sent
        tau_max = self.v.params["AM_TAU_MAX_NM"]
        pwm = [sat_int(1000 + 1000 * u, 1000, 2000, 1000) for u in rotor]  # not a number: the disarmed value
        pwm += [sat_int(1500 + 500 * x / tau_max, 1000, 2000, 1500) for x in tau]
        pwm += [0] * (16 - len(pwm))
        return M.MAVLink_servo_output_raw_message(t & 0xFFFFFFFF, 0, *pwm)

    def gps_global_origin(self, now_us: int):
        o = self.v.commander.origin
        if o is None:
            return None
        return M.MAVLink_gps_global_origin_message(latitude=i32(o.lat_deg * 1e7), longitude=i32(o.lon_deg * 1e7),
                                                   altitude=i32(o.alt_m * 1000), time_usec=now_us)

    def timesync(self, now_us: int):
        """A TIMESYNC request (tc1 = 0) in ns of the vehicle clock; the peer answers it."""
        return M.MAVLink_timesync_message(tc1=0, ts1=now_us * 1000)

    def ping(self, now_us: int):
        self._ping_seq = (self._ping_seq + 1) & 0xFFFFFFFF
        return M.MAVLink_ping_message(time_usec=now_us, seq=self._ping_seq, target_system=0, target_component=0)

    # -- the arm (dialect) -------------------------------------------------------------------
    def end_effector_state(self, now_us: int):
        core = self.v.core
        st, js = core.bus.state, core.bus.joints
        if st is None or js is None:
            return None
        R = quat_to_rot(st.q_wxyz)
        p, Re = ee_pose(st.pos_ned_m, R, js.q_rad, core.geom)
        p = p.tolist()  # floats from here on: the same values, without numpy's per-element indexing
        q = _rot_to_quat(Re.tolist())
        t = core.bus.ee_target
        if t is not None:
            err = math.dist(p, t.pos_ned_m)
            ypr = quat_to_euler_zyx(q)
            att_err = math.hypot(_wrap(t.yaw_rad - ypr[0]), t.pitch_rad - ypr[1])
            status = 2 if err <= self.v.params["EE_ACC_RAD"] else 1
            target = list(t.pos_ned_m)
        else:
            err = att_err = math.nan
            status, target = 0, _NAN3
        return M.MAVLink_end_effector_state_message(
            time_usec=now_us, position=p, q=list(q), target=target,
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

