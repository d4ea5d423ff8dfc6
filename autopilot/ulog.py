"""Onboard flight log in PX4's ULog format (https://docs.px4.io/main/en/dev_log/ulog_file_format.html).

One file per flight (arming to disarming, PX4's default SDLOG_MODE, and a 0.5 s tail:
DISARM_TAIL_US), written as a stream: header, flag bits, formats, info (`sys_name`, `ver_sw`, `ver_sw_release`, `ver_hw` = the simulator or
sensor rig actually connected, `sys_os_name`, `sys_mcu`), every parameter, then the topics and the
logged messages (every STATUSTEXT the vehicle sends, at its severity).

Topics and field names are PX4's uORB messages (msg/*.msg), each logged at PX4's default interval
(logger/logged_topics.cpp) or when it changes: vehicle_attitude, vehicle_attitude_setpoint,
vehicle_rates_setpoint, vehicle_local_position, vehicle_local_position_setpoint,
vehicle_global_position, sensor_combined, sensor_gps, battery_status, actuator_motors,
actuator_outputs, vehicle_status, vehicle_land_detected, input_rc, estimator_status,
estimator_status_flags; the arm has two topics of its own (`end_effector_state`,
`arm_joint_state`). A field this vehicle has no source for keeps PX4's documented "unknown" value
(NaN, 0, -1, false). Decisions where PX4 differs:
- sensor_combined is logged at 100 Hz (PX4: every IMU sample) and the arm's topics at 50 Hz, so a
  minute of flight stays near 1 MB for a MAVLink log download;
- vehicle_rates_setpoint is the rate the series attitude PD drives towards (AttitudeShell);
- input_rc says what is there: no RC receiver (rc_lost, no channels);
- timestamps are the sensor clock (the simulator's time, as PX4's hrt in lockstep).
pyulog, PlotJuggler and Flight Review read it.
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

from autopilot.kinematics import quat_from_euler_zyx

MAGIC = b"ULog\x01\x12\x35"
VERSION = 1
NAN = math.nan


def _fields(spec: str) -> list[tuple[str, str]]:
    """'uint64_t timestamp; float[3] x' -> [(type, name), ...]."""
    out = []
    for item in spec.split(";"):
        item = item.strip()
        if item:
            typ, name = item.split()
            out.append((typ, name))
    return out


# topic -> [(type, field)], timestamp first (uint64 microseconds, the sensor clock)
TOPICS: dict[str, list[tuple[str, str]]] = {
    "vehicle_attitude": _fields("uint64_t timestamp; uint64_t timestamp_sample; float[4] q; float[4] delta_q_reset; "
                                "uint8_t quat_reset_counter"),
    "vehicle_attitude_setpoint": _fields(
        "uint64_t timestamp; float roll_body; float pitch_body; float yaw_body; float yaw_sp_move_rate; float[4] q_d; "
        "float[3] thrust_body; bool reset_integral; bool fw_control_yaw_wheel"),
    "vehicle_rates_setpoint": _fields("uint64_t timestamp; float roll; float pitch; float yaw; float[3] thrust_body; "
                                      "bool reset_integral"),
    "vehicle_local_position": _fields(
        "uint64_t timestamp; uint64_t timestamp_sample; bool xy_valid; bool z_valid; bool v_xy_valid; bool v_z_valid; "
        "float x; float y; float z; float[2] delta_xy; uint8_t xy_reset_counter; float delta_z; "
        "uint8_t z_reset_counter; float vx; float vy; float vz; float z_deriv; float[2] delta_vxy; "
        "uint8_t vxy_reset_counter; float delta_vz; uint8_t vz_reset_counter; float ax; float ay; float az; "
        "float heading; float heading_var; float unaided_heading; float delta_heading; uint8_t heading_reset_counter; "
        "bool heading_good_for_control; float tilt_var; bool xy_global; bool z_global; uint64_t ref_timestamp; "
        "double ref_lat; double ref_lon; float ref_alt; float dist_bottom; float dist_bottom_var; "
        "bool dist_bottom_valid; uint8_t dist_bottom_sensor_bitfield; float eph; float epv; float evh; float evv; "
        "bool dead_reckoning; float vxy_max; float vz_max; float hagl_min; float hagl_max"),
    "vehicle_local_position_setpoint": _fields(
        "uint64_t timestamp; float x; float y; float z; float yaw; float yawspeed; float vx; float vy; float vz; "
        "float[3] acceleration; float[3] jerk; float[3] thrust"),
    "vehicle_global_position": _fields(
        "uint64_t timestamp; uint64_t timestamp_sample; double lat; double lon; float alt; float alt_ellipsoid; "
        "bool lat_lon_valid; bool alt_valid; float delta_alt; float delta_terrain; uint8_t lat_lon_reset_counter; "
        "uint8_t alt_reset_counter; uint8_t terrain_reset_counter; float eph; float epv; float terrain_alt; "
        "bool terrain_alt_valid; bool dead_reckoning"),
    "sensor_combined": _fields(
        "uint64_t timestamp; float[3] gyro_rad; uint32_t gyro_integral_dt; int32_t accelerometer_timestamp_relative; "
        "float[3] accelerometer_m_s2; uint32_t accelerometer_integral_dt; uint8_t accelerometer_clipping; "
        "uint8_t gyro_clipping; uint8_t accel_calibration_count; uint8_t gyro_calibration_count"),
    "sensor_gps": _fields(
        "uint64_t timestamp; uint64_t timestamp_sample; uint32_t device_id; double latitude_deg; double longitude_deg; "
        "double altitude_msl_m; double altitude_ellipsoid_m; float s_variance_m_s; float c_variance_rad; "
        "uint8_t fix_type; float eph; float epv; float hdop; float vdop; int32_t noise_per_ms; "
        "uint16_t automatic_gain_control; uint8_t jamming_state; int32_t jamming_indicator; uint8_t spoofing_state; "
        "float vel_m_s; float vel_n_m_s; float vel_e_m_s; float vel_d_m_s; float cog_rad; bool vel_ned_valid; "
        "int32_t timestamp_time_relative; uint64_t time_utc_usec; uint8_t satellites_used; float heading; "
        "float heading_offset; float heading_accuracy"),
    "battery_status": _fields(
        "uint64_t timestamp; bool connected; float voltage_v; float current_a; float current_average_a; "
        "float discharged_mah; float remaining; float scale; float time_remaining_s; float temperature; "
        "uint8_t cell_count; uint8_t source; uint8_t priority; uint16_t capacity; uint16_t cycle_count; "
        "uint16_t average_time_to_empty; uint16_t serial_number; uint16_t manufacture_date; uint16_t state_of_health; "
        "uint16_t max_error; uint8_t id; uint16_t interface_error; float[14] voltage_cell_v; "
        "float max_cell_voltage_delta; bool is_powering_off; bool is_required; uint16_t faults; uint8_t warning; "
        "uint8_t mode"),
    "actuator_motors": _fields("uint64_t timestamp; uint64_t timestamp_sample; uint16_t reversible_flags; "
                               "float[12] control"),
    "actuator_outputs": _fields("uint64_t timestamp; uint32_t noutputs; float[16] output"),
    "vehicle_status": _fields(
        "uint64_t timestamp; uint64_t armed_time; uint64_t takeoff_time; uint8_t arming_state; "
        "uint8_t latest_arming_reason; uint8_t latest_disarming_reason; uint64_t nav_state_timestamp; "
        "uint8_t nav_state_user_intention; uint8_t nav_state; uint16_t failure_detector_status; uint8_t hil_state; "
        "uint8_t vehicle_type; bool failsafe; bool failsafe_and_user_took_over; bool gcs_connection_lost; "
        "uint8_t gcs_connection_lost_counter; bool high_latency_data_link_lost; bool is_vtol; bool is_vtol_tailsitter; "
        "bool in_transition_mode; bool in_transition_to_fw; uint8_t system_type; uint8_t system_id; "
        "uint8_t component_id; bool safety_button_available; bool safety_off; bool power_input_valid; "
        "bool usb_connected; bool pre_flight_checks_pass"),
    "vehicle_land_detected": _fields(
        "uint64_t timestamp; bool freefall; bool ground_contact; bool maybe_landed; bool landed; bool in_ground_effect; "
        "bool in_descend; bool has_low_throttle; bool vertical_movement; bool horizontal_movement; "
        "bool close_to_ground_or_skipped_check"),
    "input_rc": _fields(
        "uint64_t timestamp; uint64_t timestamp_last_signal; uint8_t channel_count; int32_t rssi; bool rc_failsafe; "
        "bool rc_lost; uint16_t rc_lost_frame_count; uint16_t rc_total_frame_count; uint16_t rc_ppm_frame_length; "
        "uint8_t input_source; uint16_t[18] values; int8_t link_quality; float rssi_dbm; int8_t link_snr"),
    "estimator_status": _fields(
        "uint64_t timestamp; uint64_t timestamp_sample; float[3] output_tracking_error; uint16_t gps_check_fail_flags; "
        "uint64_t control_mode_flags; uint32_t filter_fault_flags; float pos_horiz_accuracy; float pos_vert_accuracy; "
        "float hdg_test_ratio; float vel_test_ratio; float pos_test_ratio; float hgt_test_ratio; float tas_test_ratio; "
        "float hagl_test_ratio; float beta_test_ratio; uint16_t solution_status_flags; uint8_t reset_count_vel_ne; "
        "uint8_t reset_count_vel_d; uint8_t reset_count_pos_ne; uint8_t reset_count_pod_d; uint8_t reset_count_quat; "
        "float time_slip; bool pre_flt_fail_innov_heading; bool pre_flt_fail_innov_height; "
        "bool pre_flt_fail_innov_pos_horiz; bool pre_flt_fail_innov_vel_horiz; bool pre_flt_fail_innov_vel_vert; "
        "bool pre_flt_fail_mag_field_disturbed; uint32_t accel_device_id; uint32_t gyro_device_id; "
        "uint32_t baro_device_id; uint32_t mag_device_id; uint8_t health_flags; uint8_t timeout_flags; "
        "float mag_inclination_deg; float mag_inclination_ref_deg; float mag_strength_gs; float mag_strength_ref_gs"),
    "estimator_status_flags": _fields(
        "uint64_t timestamp; uint32_t control_status_changes; bool cs_tilt_align; bool cs_yaw_align; "
        "bool cs_gnss_pos; bool cs_opt_flow; bool cs_mag_hdg; bool cs_mag_3d; bool cs_mag_dec; bool cs_in_air; "
        "bool cs_wind; bool cs_baro_hgt; bool cs_rng_hgt; bool cs_gps_hgt; bool cs_ev_pos; bool cs_ev_yaw; "
        "bool cs_ev_hgt; bool cs_fuse_beta; bool cs_mag_field_disturbed; bool cs_fixed_wing; bool cs_mag_fault; "
        "bool cs_fuse_aspd; bool cs_gnd_effect; bool cs_rng_stuck; bool cs_gnss_yaw; bool cs_mag_aligned_in_flight; "
        "bool cs_ev_vel; bool cs_synthetic_mag_z; bool cs_vehicle_at_rest; bool cs_gnss_yaw_fault; bool cs_rng_fault; "
        "bool cs_inertial_dead_reckoning; bool cs_wind_dead_reckoning; bool cs_rng_kin_consistent; bool cs_fake_pos; "
        "bool cs_fake_hgt; bool cs_gravity_vector; bool cs_mag; bool cs_ev_yaw_fault; bool cs_mag_heading_consistent; "
        "bool cs_aux_gpos; bool cs_rng_terrain; bool cs_opt_flow_terrain; bool cs_valid_fake_pos; "
        "bool cs_constant_pos; bool cs_baro_fault; bool cs_gnss_vel; uint32_t fault_status_changes; "
        "uint32_t reject_status_changes; bool reject_hor_vel; bool reject_ver_vel; bool reject_hor_pos; "
        "bool reject_ver_pos; bool reject_yaw; bool reject_airspeed; bool reject_sideslip; bool reject_hagl; "
        "bool reject_optflow_x; bool reject_optflow_y"),
    "end_effector_state": _fields("uint64_t timestamp; float[3] position; float[3] target; float position_error"),
    "arm_joint_state": _fields("uint64_t timestamp; float[2] position; float[2] velocity; float[2] effort"),
}
_CODES = {"uint64_t": "Q", "int64_t": "q", "uint32_t": "I", "int32_t": "i", "uint16_t": "H", "int16_t": "h",
          "uint8_t": "B", "int8_t": "b", "float": "f", "double": "d", "bool": "?", "char": "c"}
# PX4's logged_topics.cpp intervals (ms); 0 = every update, None = when it changes (and at 1 Hz)
INTERVAL_MS: dict[str, int | None] = {
    "vehicle_attitude": 50, "vehicle_attitude_setpoint": 50, "vehicle_rates_setpoint": 20,
    "vehicle_local_position": 100, "vehicle_local_position_setpoint": 100, "vehicle_global_position": 200,
    "sensor_combined": 10, "sensor_gps": 500, "battery_status": 200, "actuator_motors": 100, "actuator_outputs": 100,
    "vehicle_status": 500, "vehicle_land_detected": None, "input_rc": 500, "estimator_status": 200,
    "estimator_status_flags": None, "end_effector_state": 20, "arm_joint_state": 20,
}
CHANGE_PERIOD_US = 1_000_000
# The log goes on this long after the disarm, so that it shows the disarm itself (vehicle_status
# arming_state 1) and the STATUSTEXTs that explain it, which the ground links send after the step
# that disarmed (a failure detector's "motors off", a termination's reason).
DISARM_TAIL_US = 500_000
# PX4 nav_state numbers (vehicle_status.msg)
NAV_STATE = {"MANUAL": 0, "ALTCTL": 1, "POSCTL": 2, "MISSION": 3, "LOITER": 4, "RTL": 5, "ACRO": 10,
             "OFFBOARD": 14, "STABILIZED": 15, "DESCEND": 12, "TAKEOFF": 17, "LAND": 18, "FOLLOW_TARGET": 19, "ORBIT": 21}


def _struct(fields) -> struct.Struct:
    fmt = "<"
    for typ, _ in fields:
        base, _, n = typ.partition("[")
        fmt += (n.rstrip("]") if n else "") + _CODES[base]
    return struct.Struct(fmt)


_PACKERS = {name: _struct(f) for name, f in TOPICS.items()}


def _msg(kind: bytes, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), kind[0]) + payload


def _kv(typ_name: str, value: bytes) -> bytes:
    key = typ_name.encode()
    return bytes((len(key),)) + key + value


class ULogWriter:
    def __init__(self, path: Path, start_us: int, info: dict[str, str | int], params: list[tuple[str, str, float]]):
        """info values: str (char[]) or int (uint32_t, as ver_sw_release); params: (name, "float" | "int32", value)."""
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb")
        w = self._f.write
        w(MAGIC + bytes((VERSION,)) + struct.pack("<Q", start_us))
        w(_msg(b"B", bytes(16) + bytes(24)))  # compat/incompat flags, no appended data
        for name, fields in TOPICS.items():
            w(_msg(b"F", f"{name}:{''.join(f'{t} {n};' for t, n in fields)}".encode()))
        for key, val in info.items():
            if isinstance(val, int):
                w(_msg(b"I", _kv(f"uint32_t {key}", struct.pack("<I", val & 0xFFFFFFFF))))
            else:
                data = val.encode()
                w(_msg(b"I", _kv(f"char[{len(data)}] {key}", data)))
        for name, typ, val in params:
            if typ == "int32":
                w(_msg(b"P", _kv(f"int32_t {name}", struct.pack("<i", int(val)))))
            else:
                w(_msg(b"P", _kv(f"float {name}", struct.pack("<f", float(val)))))
        self._ids = {}
        for i, name in enumerate(TOPICS):
            self._ids[name] = i
            w(_msg(b"A", struct.pack("<BH", 0, i) + name.encode()))

    def log(self, topic: str, *values) -> None:
        self._f.write(_msg(b"D", struct.pack("<H", self._ids[topic]) + _PACKERS[topic].pack(*values)))

    def log_message(self, t_us: int, severity: int, text: str) -> None:
        """A logged string ('L'): level as the ASCII digit of the syslog level (= MAV_SEVERITY), as PX4."""
        level = ord("0") + min(max(int(severity), 0), 7)
        self._f.write(_msg(b"L", struct.pack("<BQ", level, t_us) + text.encode("utf-8", "replace")[:1000]))

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()


class FlightLogger:
    """The process shell's logger: opens a ULog at arming, logs each topic at its interval of
    sensor time, closes it at disarming. Files go to `directory/flight_NNN.ulg`.

    Sources: the flight core always; `vehicle` (commander, battery, GPS receiver, failure state)
    when there is one, as in the autopilot process; `nav` names the flight mode ("LOITER" for a
    core flown without a commander, as by amv-sim); `simulator()` names the plant for ver_hw;
    `controls()` the 16 values of the last HIL_ACTUATOR_CONTROLS (actuator_outputs)."""

    NAV_STATE = NAV_STATE

    def __init__(self, directory: Path | None, core, params, nav=lambda: "LOITER", rate_hz: float | None = None,
                 vehicle=None, simulator=lambda: "SITL_MUJOCO_PELICAN_ARM", controls=lambda: None):
        self.dir = Path(directory) if directory is not None else None
        self.core, self.params, self.nav = core, params, nav
        self.vehicle = vehicle
        self.simulator, self.controls = simulator, controls
        self.writer: ULogWriter | None = None
        self.files: list[Path] = []
        self._due: dict[str, int] = {}
        self._last_key: dict[str, object] = {}
        self._next_any = 0
        self._armed_us = 0
        self._status_key = None
        self._disarmed_us = None  # sensor time of the disarm while the log's tail is written
        self._takeoff_us = 0
        self._nav_us = 0
        self._nav = None
        self._last_gps = None

    # -- file ----------------------------------------------------------------------------------
    def _open(self, now_us: int) -> None:
        n = 1
        while (self.dir / f"flight_{n:03d}.ulg").exists():
            n += 1
        p = self.params
        from autopilot.params import PARAM_DEFS
        from autopilot.mavlink.telemetry import FLIGHT_SW_VERSION

        params = [(d.name, d.type, p[d.name]) for d in PARAM_DEFS]
        info = {"sys_name": "AMV", "ver_sw": "amv-0.1.0", "ver_sw_release": FLIGHT_SW_VERSION,
                "ver_hw": self.simulator(), "sys_os_name": "Linux", "sys_mcu": "amv-autopilot (Python)",
                "sys_uuid": f"AMV{getattr(self.vehicle, 'system_id', 1):05d}"}
        self.writer = ULogWriter(self.dir / f"flight_{n:03d}.ulg", now_us, info, params)
        self.files.append(self.writer.path)
        self._due = {}
        self._last_key = {}
        self._next_any = 0
        self._armed_us = now_us
        self._takeoff_us = 0
        self._disarmed_us = None

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None

    def message(self, now_us: int, severity: int, text: str) -> None:
        """A STATUSTEXT the vehicle sent: a logged message while a log is open."""
        if self.writer is not None:
            self.writer.log_message(now_us, severity, text)

    # -- the step hook -------------------------------------------------------------------------
    def after_step(self, now_us: int, out) -> None:
        if self.dir is None:
            return
        armed = self.core.armed
        if self.writer is None:
            if not armed:
                return
            self._open(now_us)
        elif not armed:
            if self._disarmed_us is None:
                self._disarmed_us = now_us
            elif now_us - self._disarmed_us >= DISARM_TAIL_US:
                self.close()
                return
        elif self._disarmed_us is not None:  # armed again within the tail: a flight of its own
            self.close()
            self._open(now_us)
        if now_us < self._next_any:
            return
        nxt = now_us + CHANGE_PERIOD_US
        for topic, interval in INTERVAL_MS.items():
            due = self._due.get(topic, 0)
            if interval is None:  # on change, and at least once a second
                key = self._change_key(topic, now_us)
                if now_us >= due or key != self._last_key.get(topic):
                    if self._log(topic, now_us, out):
                        self._last_key[topic] = key
                        self._due[topic] = due = now_us + CHANGE_PERIOD_US
                continue
            changed = topic == "vehicle_status" and self._status_changed()
            if now_us >= due or changed:
                self._log(topic, now_us, out)
                step = interval * 1000
                due = due + step if due and now_us - due < step else now_us + step
                self._due[topic] = due
            nxt = min(nxt, due)
        self._next_any = nxt if all(i is not None for i in INTERVAL_MS.values()) else min(nxt, now_us + 20_000)

    def _status_changed(self) -> bool:
        """vehicle_status is also logged when arming, nav_state or the failsafe flag change (PX4's
        commander publishes it on every change), so a log shows the moment a failsafe acted."""
        c = self.vehicle.commander if self.vehicle is not None else None
        key = (self.core.armed, self.nav(), c.failsafes.active if c is not None else False)
        changed = key != self._status_key
        self._status_key = key
        return changed

    def _change_key(self, topic: str, now_us: int):
        c = self.vehicle.commander if self.vehicle is not None else None
        if topic == "vehicle_land_detected":
            return (c.landed, c.landed_state) if c is not None else None
        h = self.core.estimator_health(now_us)
        return (h.tilt_aligned, h.position_valid, h.height_valid, tuple(s.name for s in h.sources
                                                                          if h.fusing(s.name, now_us)))

    def _log(self, topic: str, t: int, out) -> bool:
        return getattr(self, "_" + topic)(self.writer, t, out) is not False

    # -- topics: each returns False when it has nothing to log ---------------------------------
    def _vehicle_attitude(self, w, t, out):
        a = self.core.attitude_estimate()
        if a is None:
            return False
        w.log("vehicle_attitude", t, a.time_us, *a.q_wxyz, 0.0, 0.0, 0.0, 0.0, 0)

    def _thrust_norm(self, thrust_n: float) -> float:
        return thrust_n / (4.0 * self.params["CA_ROT_TMAX_N"])

    def _vehicle_attitude_setpoint(self, w, t, out):
        sp = self.core.bus.attitude_sp
        if sp is None:
            return False
        q = quat_from_euler_zyx(sp.yaw_rad, sp.pitch_rad, sp.roll_rad)
        w.log("vehicle_attitude_setpoint", t, sp.roll_rad, sp.pitch_rad, sp.yaw_rad, 0.0, *q, 0.0, 0.0,
              -self._thrust_norm(sp.thrust_n), False, False)

    def _vehicle_rates_setpoint(self, w, t, out):
        r = self.core.attitude.rates_setpoint()
        sp = self.core.bus.attitude_sp
        if r is None or sp is None:
            return False
        w.log("vehicle_rates_setpoint", t, *r, 0.0, 0.0, -self._thrust_norm(sp.thrust_n), False)

    def _origin(self):
        return self.vehicle.commander.origin if self.vehicle is not None else None

    def _vehicle_local_position(self, w, t, out):
        st = self.core.bus.state
        if st is None:
            return False
        h = self.core.estimator_health(t)
        o = self._origin()
        p, v, a = st.pos_ned_m, st.vel_ned_m_s, st.acc_ned_m_s2
        evv = math.sqrt(h.vel_var_ned_m2_s2[2]) if math.isfinite(h.vel_var_ned_m2_s2[2]) else NAN
        w.log("vehicle_local_position", t, st.time_us, h.position_valid, h.height_valid, h.velocity_valid,
              h.velocity_valid, *p, 0.0, 0.0, 0, 0.0, 0, *v, v[2], 0.0, 0.0, 0, 0.0, 0, *a, st.yaw_rad,
              h.att_var_rad2[2], NAN, 0.0, 0, h.yaw_aligned, h.att_var_rad2[0] + h.att_var_rad2[1],
              o is not None, o is not None, 0, o.lat_deg if o else NAN, o.lon_deg if o else NAN,
              o.alt_m if o else NAN, NAN, NAN, False, 0, h.pos_horiz_accuracy_m, h.pos_vert_accuracy_m,
              h.vel_accuracy_m_s, evv, h.dead_reckoning, 0.0, 0.0, 0.0, 0.0)

    def _vehicle_local_position_setpoint(self, w, t, out):
        ref = self.core.bus.reference
        if ref is None:
            return False
        sp = self.core.bus.attitude_sp
        thrust = -self._thrust_norm(sp.thrust_n) if sp is not None else NAN
        w.log("vehicle_local_position_setpoint", t, *ref.pos_ned_m, ref.yaw_rad, NAN, *ref.vel_ned_m_s,
              NAN, NAN, NAN, NAN, NAN, NAN, 0.0, 0.0, thrust)

    def _vehicle_global_position(self, w, t, out):
        st, o = self.core.bus.state, self._origin()
        if st is None or o is None:
            return False
        h = self.core.estimator_health(t)
        lat, lon, alt = o.to_global(*st.pos_ned_m)
        w.log("vehicle_global_position", t, st.time_us, lat, lon, alt, alt, h.position_valid, h.height_valid, 0.0,
              0.0, 0, 0, 0, h.pos_horiz_accuracy_m, h.pos_vert_accuracy_m, NAN, False, h.dead_reckoning)

    def _sensor_combined(self, w, t, out):
        imu = self.core.sensors.imu
        if not imu.present:
            return False
        acc, gyr = imu.value
        dt = imu.time_us - imu.prev_us if imu.prev_us is not None else 0
        w.log("sensor_combined", imu.time_us, *gyr, dt, 0, *acc, dt, 0, 0, 0, 0)

    def _sensor_gps(self, w, t, out):
        v = self.vehicle
        g = v.last_gps if v is not None else None
        if g is not None:
            if g is self._last_gps:
                return False
            self._last_gps = g
            vn, ve, vd = g.vel_ned_m_s
            lat, lon, alt, fix, sats, eph, epv = g.lat_deg, g.lon_deg, g.alt_m, g.fix_type, g.satellites, g.eph_m, g.epv_m
        else:
            mon = self.core.sensors.gps
            if not mon.present or mon.time_us == self._last_gps:
                return False
            self._last_gps = mon.time_us
            lat, lon, alt, (vn, ve, vd) = mon.value
            fix, sats, eph, epv = 3, 0, NAN, NAN
        w.log("sensor_gps", t, t, 0, lat, lon, alt, alt, NAN, NAN, fix, eph, epv, NAN, NAN, 0, 0, 0, 0, 0,
              math.hypot(vn, ve), vn, ve, vd, math.atan2(ve, vn), True, 0, 0, sats, NAN, NAN, NAN)

    def _battery_status(self, w, t, out):
        if self.vehicle is None:
            return False
        volt, amp, pct = self.vehicle.battery(t)
        cells = [volt / 4.0] * 4 + [0.0] * 10
        w.log("battery_status", t, True, volt, amp, amp, -1.0, pct / 100.0, 1.0, NAN, NAN, 4, 0, 0, 0, 0, 0, 0, 0,
              0, 0, 1, 0, *cells, 0.0, False, False, 0, 0 if pct > 15 else 1, 0)

    def _actuator_motors(self, w, t, out):
        armed = self.core.armed
        w.log("actuator_motors", t, t, 0, *(u if armed else NAN for u in out.rotor_cmd), *([NAN] * 8))

    def _actuator_outputs(self, w, t, out):
        c = self.controls()
        if c is None:
            tau_max = self.params["AM_TAU_MAX_NM"]
            c = [*out.rotor_cmd, *(x / tau_max for x in out.joint_tau_nm)] + [0.0] * 10
        w.log("actuator_outputs", t, 6, *list(c)[:16])

    def _vehicle_status(self, w, t, out):
        v = self.vehicle
        armed = self.core.armed
        nav = self.nav()
        if nav != self._nav:
            self._nav, self._nav_us = nav, t
        nav_state = NAV_STATE.get(nav, 4)
        failsafe = gcs_lost = False
        checks_ok = armed
        sid, cid = 1, 1
        if v is not None:
            c = v.commander
            failsafe = c.failsafes.active
            gcs_lost = c.failsafes.gcs_lost
            checks_ok = not c.prearm_problems()
            sid, cid = v.system_id, v.component_id
            if not self._takeoff_us and not c.landed:
                self._takeoff_us = t
        w.log("vehicle_status", t, self._armed_us, self._takeoff_us, 2 if armed else 1, 4, 0, self._nav_us,
              nav_state, nav_state, 0, 0, 1, failsafe, False, gcs_lost, 0, False, False, False, False, False, 2,
              sid, cid, False, True, True, False, checks_ok)

    def _vehicle_land_detected(self, w, t, out):
        v = self.vehicle
        if v is None:
            return False
        c = v.commander
        landing = c.landed_state == 4  # MAV_LANDED_STATE_LANDING
        w.log("vehicle_land_detected", t, False, c.landed, c.landed, c.landed, False, landing, self.core.idle,
              False, False, c.landed)

    def _input_rc(self, w, t, out):
        w.log("input_rc", t, 0, 0, -1, False, True, 0, 0, 0, 0, *([0] * 18), -1, NAN, -1)

    def _estimator_status(self, w, t, out):
        h = self.core.estimator_health(t)
        w.log("estimator_status", t, t, 0.0, 0.0, 0.0, 0, control_mode_flags(h, t), 0, _nz(h.pos_horiz_accuracy_m),
              _nz(h.pos_vert_accuracy_m), h.ratio("grav_mag", "ev_att"), h.ratio("gnss_vel"),
              h.ratio("ev_pos", "gnss_pos"), h.ratio("baro_hgt", "ev_pos"), 0.0, 0.0, 0.0, solution_status(h), 0, 0, 0,
              0, 0, 0.0, False, False, False, False, False, False, 0, 0, 0, 0, 0, 0, NAN, NAN, NAN, NAN)

    def _estimator_status_flags(self, w, t, out):
        h = self.core.estimator_health(t)
        f = h.fusing
        in_air = not self.vehicle.commander.landed if self.vehicle is not None else self.core.armed
        w.log("estimator_status_flags", t, 0, h.tilt_aligned, h.yaw_aligned, f("gnss_pos", t), False,
              f("grav_mag", t), False, False, in_air, False, f("baro_hgt", t), False, False, f("ev_pos", t),
              f("ev_att", t), f("ev_pos", t), False, False, False, False, False, False, False, False, False, False,
              False, False, False, False, h.dead_reckoning, False, False, False, False, False, False, False, False,
              False, False, False, False, h.attitude_valid and not h.position_valid, False, f("gnss_vel", t),
              0, 0, False, False, False, False, False, False, False, False, False, False)

    def _end_effector_state(self, w, t, out):
        ee = self.core.ee_position_ned()
        if ee is None:
            return False
        tgt = self.core.bus.ee_target
        nan3 = (NAN,) * 3
        pos = tgt.pos_ned_m if tgt is not None else nan3
        err = math.dist(ee, pos) if tgt is not None else NAN
        w.log("end_effector_state", t, *ee, *pos, err)

    def _arm_joint_state(self, w, t, out):
        js = self.core.bus.joints
        if js is None:
            return False
        w.log("arm_joint_state", t, *js.q_rad, *js.qdot_rad_s, *out.joint_tau_nm)


def _nz(x: float) -> float:
    return x if math.isfinite(x) else NAN


# estimator_status.control_mode_flags bits (EstimatorStatus.msg)
CS = {"tilt_align": 0, "yaw_align": 1, "gnss_pos": 2, "mag_hdg": 4, "in_air": 7, "baro_hgt": 9, "ev_pos": 12,
      "ev_yaw": 13, "ev_hgt": 14, "gnss_vel": 44}


def control_mode_flags(h, now_us: int) -> int:
    bits = 0
    for name, on in (("tilt_align", h.tilt_aligned), ("yaw_align", h.yaw_aligned),
                     ("gnss_pos", h.fusing("gnss_pos", now_us)), ("mag_hdg", h.fusing("grav_mag", now_us)),
                     ("baro_hgt", h.fusing("baro_hgt", now_us)), ("ev_pos", h.fusing("ev_pos", now_us)),
                     ("ev_yaw", h.fusing("ev_att", now_us)), ("ev_hgt", h.fusing("ev_pos", now_us)),
                     ("gnss_vel", h.fusing("gnss_vel", now_us))):
        if on:
            bits |= 1 << CS[name]
    return bits


def solution_status(h) -> int:
    """estimator_status.solution_status_flags (bits 0..9 as EstimatorStatus.msg lists them)."""
    bits = 0
    if h.attitude_valid:
        bits |= 1
    if h.velocity_valid:
        bits |= 2 | 4
    if h.position_valid:
        bits |= 8 | 16 | 256 | 512
    if h.height_valid:
        bits |= 32
    if h.attitude_valid and not h.position_valid:
        bits |= 128
    return bits
