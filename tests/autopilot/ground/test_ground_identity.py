"""Who the vehicle says it is and what it streams, as MAVSDK and QGroundControl read it (contract §1-§3).

Every test drives the in-process vehicle (real plant, fake sensor clock) through its ground links only.
"""

from __future__ import annotations

import pytest

from mavlink_dialect import mavlink as M

HB = M.MAVLINK_MSG_ID_HEARTBEAT
PREARM_CHECK = 0x10000000


def custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)

GPS_BIT = M.MAV_SYS_STATUS_SENSOR_GPS  # 32


def test_heartbeat_identifies_a_px4_quadrotor_booted_in_auto_loiter_and_standby(ground_sim):
    # Given a vehicle that booted on the ground and has a valid estimate
    sim = ground_sim
    # When the ground station reads its heartbeat
    hb = sim.last("HEARTBEAT")
    # Then it is a PX4 quadrotor with the PX4 custom mode AUTO LOITER (4/3), standby, not armed
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert hb.type == M.MAV_TYPE_QUADROTOR
    assert hb.autopilot == M.MAV_AUTOPILOT_PX4 == 12
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == custom_mode(4, 3) == 50593792
    assert (hb.custom_mode >> 16) & 0xFF == 4 and hb.custom_mode >> 24 == 3
    assert hb.system_status == M.MAV_STATE_STANDBY
    assert hb.mavlink_version == 3


def test_heartbeat_reports_active_and_the_armed_flag_once_armed(ground_sim):
    # Given a vehicle on the ground
    sim = ground_sim
    # When it is armed
    ack = sim.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    mark = sim.mark()
    sim.fly(1.1)
    # Then the next heartbeat says ACTIVE with SAFETY_ARMED and still the custom-mode flag
    hb = sim.heartbeat(mark)
    assert hb.system_status == M.MAV_STATE_ACTIVE
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def test_heartbeat_is_sent_at_1_hz_on_every_link(ground_sim):
    # Given both links (API "onboard" and GCS "normal")
    sim = ground_sim
    t0 = sim.now_us
    # When 5 s pass
    sim.fly(5.0)
    # Then each link got a heartbeat every second
    for link in ("api", "gcs"):
        times = [r.t_us for r in sim.rx("HEARTBEAT", link=link) if r.t_us >= t0]
        assert len(times) == 5, (link, times)
        gaps = [b - a for a, b in zip(times, times[1:])]
        assert all(abs(g - 1_000_000) <= 20_000 for g in gaps), (link, gaps)


def test_autopilot_version_request_is_answered_before_the_accepted_ack_with_mission_int(ground_sim):
    # Given a connected ground station (MAVSDK's first request after connecting)
    sim = ground_sim
    # When it sends REQUEST_MESSAGE(148) with params 2-7 NaN
    mark = sim.send(sim.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    sim.fly(0.05)
    # Then AUTOPILOT_VERSION (with the MISSION_INT capability) arrives, and then COMMAND_ACK ACCEPTED
    got = [r for r in sim.rx(None, mark) if r.type in ("AUTOPILOT_VERSION", "COMMAND_ACK")]
    assert [r.type for r in got] == ["AUTOPILOT_VERSION", "COMMAND_ACK"]
    version, ack = got[0].msg, got[1].msg
    assert version.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert version.capabilities & M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    assert version.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert version.flight_sw_version >> 24 == 1  # a real PX4 version number for QGC's metadata
    assert ack.command == M.MAV_CMD_REQUEST_MESSAGE and ack.result == M.MAV_RESULT_ACCEPTED
    assert (ack.target_system, ack.target_component) == (245, 190)


def test_request_autopilot_capabilities_520_is_answered_with_autopilot_version(ground_sim):
    # Given MAVSDK's fallback after a failed REQUEST_MESSAGE(148)
    sim = ground_sim
    # When it sends MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES with param1 = 1
    mark = sim.send(sim.command_long(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1))
    sim.fly(0.05)
    # Then AUTOPILOT_VERSION comes first, then the ACK ACCEPTED
    got = [r.type for r in sim.rx(None, mark) if r.type in ("AUTOPILOT_VERSION", "COMMAND_ACK")]
    assert got == ["AUTOPILOT_VERSION", "COMMAND_ACK"]
    assert sim.replies("COMMAND_ACK", mark)[0].result == M.MAV_RESULT_ACCEPTED
    assert sim.replies("AUTOPILOT_VERSION", mark)[0].capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT


def test_ping_request_is_answered_with_the_same_time_and_seq_addressed_to_the_sender(ground_sim):
    # Given MAVSDK's 5 s ping (target 0/0)
    sim = ground_sim
    # When the request arrives
    mark = sim.send(M.MAVLink_ping_message(123_456_789, 42, 0, 0))
    sim.fly(0.02)
    # Then one PING comes back with the same time_usec and seq, targeted at 245/190
    pings = [m for m in sim.replies("PING", mark) if m.target_system != 0]  # not the vehicle's own requests
    assert len(pings) == 1
    p = pings[0]
    assert (p.time_usec, p.seq) == (123_456_789, 42)
    assert (p.target_system, p.target_component) == (245, 190)


def test_home_position_request_is_denied_before_home_and_answered_once_home_exists(make_sim):
    # Given a vehicle that has not run a single sensor step (no estimate, no home)
    sim = make_sim("ground")
    # When MAVSDK's telemetry plugin requests HOME_POSITION
    ack = sim.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
    # Then there is none to send yet (MAVSDK re-requests every 2 s)
    assert ack.result != M.MAV_RESULT_ACCEPTED
    # And when the estimate and GPS origin exist, the same request gets HOME_POSITION before ACCEPTED
    sim.fly(1.5)
    mark = sim.send(sim.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION))
    sim.fly(0.02)
    got = [r for r in sim.rx(None, mark) if r.type in ("HOME_POSITION", "COMMAND_ACK")]
    assert [r.type for r in got][:2] == ["HOME_POSITION", "COMMAND_ACK"]
    assert got[1].msg.result == M.MAV_RESULT_ACCEPTED
    home = got[0].msg
    assert abs(home.latitude * 1e-7 - 47.3977) < 0.001 and abs(home.longitude * 1e-7 - 8.5456) < 0.001
    assert (home.x, home.y, home.z) == pytest.approx(sim.home, abs=1e-4)


def test_set_message_interval_changes_a_stream_rate_and_minus_one_stops_it(ground_sim):
    # Given the API link streaming ATTITUDE at its default rate
    sim = ground_sim
    t0 = sim.now_us
    sim.fly(2.0)
    default = sim.rate_hz("ATTITUDE", "api", t0, sim.now_us)
    assert default >= 10
    # When MAVSDK's set_rate_attitude(2 Hz) sends SET_MESSAGE_INTERVAL(ATTITUDE, 500 000 us)
    ack = sim.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 500_000)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    t1 = sim.now_us
    sim.fly(4.0)
    # Then the measured rate is 2 Hz
    assert sim.rate_hz("ATTITUDE", "api", t1 + 100_000, sim.now_us) == pytest.approx(2.0, abs=0.3)
    # And when the interval is -1 the stream stops
    ack = sim.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    t2 = sim.now_us
    sim.fly(2.0)
    assert sim.rate_hz("ATTITUDE", "api", t2 + 20_000, sim.now_us) == 0
    # And interval 0 restores the default rate
    ack = sim.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 0)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    t3 = sim.now_us
    sim.fly(2.0)
    assert sim.rate_hz("ATTITUDE", "api", t3, sim.now_us) == pytest.approx(default, rel=0.15)


def test_set_message_interval_cannot_stop_the_heartbeat(ground_sim):
    # Given a connected vehicle
    sim = ground_sim
    # When a client asks to stop the HEARTBEAT stream
    sim.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, HB, -1)
    t0 = sim.now_us
    sim.fly(3.0)
    # Then the heartbeat keeps coming at 1 Hz on both links
    for link in ("api", "gcs"):
        assert sim.rate_hz("HEARTBEAT", link, t0, sim.now_us) == pytest.approx(1.0, abs=0.34), link


def test_request_message_for_an_unknown_id_is_denied(ground_sim):
    # Given a vehicle that cannot build message 9999
    sim = ground_sim
    # When it is requested
    mark = sim.mark()
    ack = sim.command(M.MAV_CMD_REQUEST_MESSAGE, 9999)
    # Then the ACK is DENIED (PX4) and nothing else is sent for it
    assert ack.result == M.MAV_RESULT_DENIED
    assert not sim.replies("AUTOPILOT_VERSION", mark)


def test_an_unknown_command_is_unsupported(ground_sim):
    # Given a vehicle on the ground
    sim = ground_sim
    before = sim.snapshot()
    # When it receives a command it does not know (31999)
    mark = sim.mark()
    ack = sim.command(31999, 1, 2, 3, 4, 5, 6, 7)
    sim.fly(0.02)
    # Then the ACK is UNSUPPORTED with the same command id, addressed to the sender, and nothing changed
    assert ack.command == 31999 and ack.result == M.MAV_RESULT_UNSUPPORTED
    assert (ack.target_system, ack.target_component) == (245, 190)
    assert any("31999" in t for t in sim.texts(mark))
    assert sim.snapshot()["armed"] == before["armed"] and sim.nav == before["nav"]


# -- default streams ----------------------------------------------------------------------------

def test_default_streams_follow_the_link_profile(ground_sim):
    # Given the API link ("onboard" profile, MAVSDK) and the GCS link ("normal" profile, QGC)
    sim = ground_sim
    t0 = sim.now_us
    # When 4 s of telemetry are recorded without any request
    sim.fly(4.0)
    t1 = sim.now_us

    def rate(t, link):
        return sim.rate_hz(t, link, t0, t1)

    # Then the onboard profile has PX4's higher rates and the normal profile QGC's
    assert rate("SYS_STATUS", "api") == pytest.approx(5, abs=0.5)
    assert rate("SYS_STATUS", "gcs") == pytest.approx(1, abs=0.3)
    assert rate("EXTENDED_SYS_STATE", "api") == pytest.approx(5, abs=0.5)
    assert rate("EXTENDED_SYS_STATE", "gcs") == pytest.approx(1, abs=0.3)
    for t in ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "ATTITUDE", "ATTITUDE_QUATERNION"):
        assert rate(t, "api") >= 10, t
    assert rate("GLOBAL_POSITION_INT", "gcs") == pytest.approx(5, abs=0.5)
    assert rate("ATTITUDE", "gcs") == pytest.approx(15, abs=1)
    assert rate("VFR_HUD", "gcs") == pytest.approx(4, abs=0.5)
    assert rate("ATTITUDE_QUATERNION", "gcs") == pytest.approx(10, abs=1)  # PX4's normal profile
    assert rate("HIGHRES_IMU", "gcs") == 0  # onboard profile only
    assert rate("HIGHRES_IMU", "api") == pytest.approx(50, abs=2)
    assert rate("ATTITUDE", "api") == pytest.approx(100, abs=3)
    for link in ("api", "gcs"):
        assert rate("HOME_POSITION", link) == pytest.approx(0.5, abs=0.26), link
        assert rate("BATTERY_STATUS", link) == pytest.approx(0.5, abs=0.26), link
        assert rate("GPS_RAW_INT", link) >= 1, link
        assert rate("MISSION_CURRENT", link) == pytest.approx(1, abs=0.3), link


def test_sys_status_reports_prearm_and_gps_present_enabled_and_healthy_with_a_valid_estimate(ground_sim):
    # Given a vehicle on the ground whose estimate is valid and GPS has a 3D fix
    sim = ground_sim
    sim.fly(1.1)  # one more SYS_STATUS on the 1 Hz GCS link too
    assert sim.core.state_valid and sim.vehicle.gps_ok
    # When MAVSDK evaluates SYS_STATUS for its health flags
    s = sim.last("SYS_STATUS")
    # Then is_armable (PREARM_CHECK in health) and is_global_position_ok (GPS in present and health) are true
    assert s.onboard_control_sensors_present & PREARM_CHECK
    assert s.onboard_control_sensors_enabled & PREARM_CHECK
    assert s.onboard_control_sensors_health & PREARM_CHECK
    assert s.onboard_control_sensors_present & GPS_BIT and s.onboard_control_sensors_health & GPS_BIT
    for bit in (M.MAV_SYS_STATUS_SENSOR_3D_GYRO, M.MAV_SYS_STATUS_SENSOR_3D_ACCEL, M.MAV_SYS_STATUS_SENSOR_3D_MAG):
        assert s.onboard_control_sensors_present & bit and s.onboard_control_sensors_health & bit
    # And the battery reads as a full 4S pack
    assert 14_000 < s.voltage_battery < 17_000 and 90 <= s.battery_remaining <= 100
    # And the GCS link reports the same
    g = sim.last("SYS_STATUS", "gcs")
    assert g.onboard_control_sensors_health & PREARM_CHECK and g.onboard_control_sensors_health & GPS_BIT


def test_extended_sys_state_is_on_ground_when_landed_and_in_air_after_takeoff(ground_sim):
    # Given a vehicle on the ground
    sim = ground_sim
    # Then EXTENDED_SYS_STATE says ON_GROUND on both links
    assert sim.last("EXTENDED_SYS_STATE").landed_state == M.MAV_LANDED_STATE_ON_GROUND
    assert sim.last("EXTENDED_SYS_STATE", "gcs").landed_state == M.MAV_LANDED_STATE_ON_GROUND
    # When it takes off (MAVSDK arm + takeoff)
    mark = sim.mark()
    sim.takeoff()
    # Then it reported TAKEOFF during the climb and IN_AIR once hovering
    states = [m.landed_state for m in sim.replies("EXTENDED_SYS_STATE", mark)]
    assert M.MAV_LANDED_STATE_TAKEOFF in states
    assert sim.last("EXTENDED_SYS_STATE").landed_state == M.MAV_LANDED_STATE_IN_AIR
    assert sim.last("EXTENDED_SYS_STATE", "gcs").landed_state == M.MAV_LANDED_STATE_IN_AIR
