"""The ULog the autopilot writes in flight, as PX4 writes it: every topic PX4 logs for this kind of
vehicle with PX4's field names and intervals, plausible values from a real hover, the logged
messages, and ulog_info listing it all (in-process vehicle, fake sensor clock)."""

from __future__ import annotations

import math
import shutil
import subprocess
import sys

import pytest

pyulog = pytest.importorskip("pyulog")

from autopilot.ulog import TOPICS, FlightLogger  # noqa: E402

# Fields of PX4's msg/*.msg each topic must carry (a selection per topic: the ones Flight Review,
# PlotJuggler layouts and PX4's own analysis scripts read).
PX4_FIELDS = {
    "vehicle_attitude": ["timestamp", "timestamp_sample", "q[0]", "q[3]", "delta_q_reset[0]", "quat_reset_counter"],
    "vehicle_attitude_setpoint": ["roll_body", "pitch_body", "yaw_body", "q_d[0]", "thrust_body[2]"],
    "vehicle_rates_setpoint": ["roll", "pitch", "yaw", "thrust_body[2]"],
    "vehicle_local_position": ["x", "y", "z", "vx", "vy", "vz", "ax", "heading", "xy_valid", "z_valid",
                               "v_xy_valid", "ref_lat", "ref_lon", "ref_alt", "eph", "epv", "evh", "dead_reckoning"],
    "vehicle_local_position_setpoint": ["x", "y", "z", "yaw", "vx", "vy", "vz", "acceleration[0]", "thrust[2]"],
    "vehicle_global_position": ["lat", "lon", "alt", "eph", "epv", "lat_lon_valid", "dead_reckoning"],
    "sensor_combined": ["gyro_rad[0]", "gyro_integral_dt", "accelerometer_m_s2[2]", "accelerometer_integral_dt",
                        "accelerometer_timestamp_relative"],
    "sensor_gps": ["latitude_deg", "longitude_deg", "altitude_msl_m", "fix_type", "eph", "epv", "vel_n_m_s",
                   "vel_d_m_s", "satellites_used", "cog_rad"],
    "battery_status": ["voltage_v", "current_a", "remaining", "cell_count", "voltage_cell_v[0]", "connected",
                       "warning"],
    "actuator_motors": ["control[0]", "control[3]", "timestamp_sample"],
    "actuator_outputs": ["noutputs", "output[0]", "output[5]"],
    "vehicle_status": ["arming_state", "nav_state", "failsafe", "system_id", "component_id", "system_type",
                       "vehicle_type", "pre_flight_checks_pass", "armed_time", "takeoff_time"],
    "vehicle_land_detected": ["landed", "maybe_landed", "ground_contact", "freefall", "in_descend"],
    "input_rc": ["channel_count", "rssi", "rc_lost", "rc_failsafe", "values[0]", "input_source"],
    "estimator_status": ["pos_horiz_accuracy", "pos_vert_accuracy", "hdg_test_ratio", "vel_test_ratio",
                         "pos_test_ratio", "hgt_test_ratio", "control_mode_flags", "solution_status_flags"],
    "estimator_status_flags": ["cs_tilt_align", "cs_yaw_align", "cs_ev_pos", "cs_gnss_pos", "cs_baro_hgt",
                               "cs_mag_hdg", "cs_in_air"],
    "end_effector_state": ["position[0]", "target[0]", "position_error"],
    "arm_joint_state": ["position[1]", "velocity[1]", "effort[1]"],
}


def test_the_topics_have_px4s_fields():
    for topic, want in PX4_FIELDS.items():
        have = set()
        for typ, field in TOPICS[topic]:
            n = typ.partition("[")[2].rstrip("]")
            have |= {f"{field}[{i}]" for i in range(int(n))} if n else {field}
        assert set(want) <= have, (topic, set(want) - have)


def logged(sim, log):
    """Wire a FlightLogger to an in-process vehicle as the autopilot process does: every STATUSTEXT
    it sends, and every core step after it ran."""
    sim.ground.on_statustext = log.message
    step = sim.core.step

    def logged_step(t):
        out = step(t)
        log.after_step(t, out)
        return out

    sim.core.step = logged_step
    return log


@pytest.fixture(scope="module")
def flight_log(tmp_path_factory, sim_factory):
    """An in-process vehicle (as the autopilot process) armed, taken off and hovering 3 s, logged."""
    d = tmp_path_factory.mktemp("ulog")
    sim = sim_factory("ground")
    log = logged(sim, FlightLogger(d, sim.core, sim.params, lambda: sim.commander.nav, vehicle=sim.vehicle,
                                   simulator=lambda: "SITL_MUJOCO_PELICAN_ARM"))
    sim.fly(0.5)
    sim.takeoff()
    sim.fly(3.0)
    log.close()
    assert len(log.files) == 1
    return log.files[0], sim


def test_flight_log_has_every_px4_topic_with_plausible_values(flight_log):
    path, sim = flight_log
    log = pyulog.ULog(str(path))
    data = {d.name: d.data for d in log.data_list}
    assert set(PX4_FIELDS) <= set(data), set(PX4_FIELDS) - set(data)
    for topic, want in PX4_FIELDS.items():
        assert set(want) <= set(data[topic]), (topic, set(want) - set(data[topic]))
    home_d = sim.home[2]
    lp = data["vehicle_local_position"]
    assert home_d - lp["z"][-1] == pytest.approx(2.0, abs=0.1)  # hovering 2 m above home (NED: z up is negative)
    assert lp["xy_valid"][-1] == 1 and lp["eph"][-1] < 0.05  # motion capture: mm-level
    assert lp["ref_lat"][-1] == pytest.approx(47.3977, abs=1e-3)
    # PX4's intervals: 100 ms local position, 50 ms attitude, 20 ms rates setpoint
    dt = lambda t: float(sum(b - a for a, b in zip(t, t[1:])) / (len(t) - 1))  # noqa: E731
    assert dt(lp["timestamp"]) == pytest.approx(100_000, rel=0.05)
    assert dt(data["vehicle_attitude"]["timestamp"]) == pytest.approx(50_000, rel=0.05)
    assert dt(data["vehicle_rates_setpoint"]["timestamp"]) == pytest.approx(20_000, rel=0.05)
    st = data["vehicle_status"]
    assert st["arming_state"][-1] == 2 and st["nav_state"][-1] == 4 and st["system_type"][-1] == 2
    assert st["takeoff_time"][-1] > st["armed_time"][-1] > 0
    ld = data["vehicle_land_detected"]
    assert ld["landed"][0] == 1 and ld["landed"][-1] == 0  # logged on change: ground, then in the air
    assert data["input_rc"]["rc_lost"][-1] == 1 and data["input_rc"]["channel_count"][-1] == 0  # no receiver
    assert data["battery_status"]["cell_count"][-1] == 4 and 14.0 < data["battery_status"]["voltage_v"][-1] < 16.7
    gps = data["sensor_gps"]
    assert gps["fix_type"][-1] == 3 and abs(gps["latitude_deg"][-1] - 47.3977) < 1e-3
    sc = data["sensor_combined"]
    assert sc["accelerometer_m_s2[2]"][-1] == pytest.approx(-9.8, abs=0.5)  # hovering: specific force up
    assert sc["gyro_integral_dt"][-1] == 2000  # the 500 Hz IMU
    es, ef = data["estimator_status"], data["estimator_status_flags"]
    assert 0 < es["pos_horiz_accuracy"][-1] < 0.05 and 0 <= es["pos_test_ratio"][-1] < 1
    assert ef["cs_ev_pos"][-1] == 1 and ef["cs_tilt_align"][-1] == 1 and ef["cs_gnss_pos"][-1] == 0
    motors = data["actuator_motors"]
    assert all(0.2 < motors[f"control[{i}]"][-1] < 0.8 for i in range(4))  # hover thrust
    assert math.isnan(motors["control[4]"][-1])  # no fifth motor: NaN, as PX4
    rs = data["vehicle_rates_setpoint"]
    assert all(abs(rs[a][-1]) < 1.0 for a in ("roll", "pitch", "yaw"))
    # every STATUSTEXT sent while armed is a logged message
    texts = [m.message for m in log.logged_messages]
    assert "Takeoff complete" in texts


def test_ulog_info_lists_every_topic(flight_log):
    path, _ = flight_log
    exe = shutil.which("ulog_info") or str(sys.prefix + "/bin/ulog_info")
    r = subprocess.run([exe, "-v", str(path)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    for topic in PX4_FIELDS:
        assert topic in r.stdout, topic
    assert "ver_hw: SITL_MUJOCO_PELICAN_ARM" in r.stdout


def test_the_log_ends_after_the_disarm_with_the_text_that_explains_it(tmp_path, sim_factory):
    """DISARM_TAIL_US: the disarm and its STATUSTEXT (sent by the ground links after the step that
    disarmed) are in the flight's log; arming again within the tail starts a log of its own."""
    from mavlink_dialect import mavlink as M

    sim = sim_factory("ground")
    log = logged(sim, FlightLogger(tmp_path, sim.core, sim.params, lambda: sim.commander.nav, vehicle=sim.vehicle))
    sim.fly(0.5)
    assert sim.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    sim.fly(0.5)
    assert sim.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == M.MAV_RESULT_ACCEPTED
    sim.fly(0.2)  # (other params than the first time: an identical COMMAND_LONG would be a retransmission)
    assert sim.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0).result == M.MAV_RESULT_ACCEPTED
    sim.fly(0.5)
    assert sim.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0).result == M.MAV_RESULT_ACCEPTED
    sim.fly(1.0)
    assert len(log.files) == 2 and log.writer is None
    for path in log.files:
        u = pyulog.ULog(str(path))
        st = u.get_dataset("vehicle_status").data
        assert st["arming_state"][0] == 2 and st["arming_state"][-1] == 1
        assert "Disarmed by external command" in [m.message for m in u.logged_messages]
