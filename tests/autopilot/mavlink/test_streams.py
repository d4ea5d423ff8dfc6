"""Stream tables and per-link stream state (autopilot.mavlink.streams), sans-IO with fake time.

Pinned: each link kind gets PX4's table (configure_streams_to_default) for every message with a
source here, the rest of PX4's table listed with a reason; intervals keep their mean on a coarser
poll clock (a 200 Hz stream on 2 ms polls sends 200 a second); 0 restores the default, -1 stops;
GET_MESSAGE_INTERVAL reports -1 for a stopped stream; stream commands answer FAILED where PX4's
set_message_interval fails (HEARTBEAT, no such stream).
"""

from __future__ import annotations

import math

from mavlink_dialect import mavlink as M

from autopilot.mavlink.streams import (
    NO_SOURCE,
    PX4_STREAMS,
    UNLIMITED,
    LinkStreams,
    StreamService,
    message_id,
)

NAN = math.nan


class FakeTelemetry:
    """Builders for a handful of messages; HOME_POSITION has nothing to say yet."""

    def __init__(self):
        self.builders = {M.MAVLINK_MSG_ID_ATTITUDE: None, M.MAVLINK_MSG_ID_HIGHRES_IMU: None,
                         M.MAVLINK_MSG_ID_GPS_RAW_INT: None, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: None,
                         M.MAVLINK_MSG_ID_HOME_POSITION: None, M.MAVLINK_MSG_ID_SYS_STATUS: None}
        self.built = []

    def build(self, mid, now_us):
        if mid == M.MAVLINK_MSG_ID_HOME_POSITION:
            return None
        self.built.append(mid)
        return ("msg", mid, now_us)


def test_onboard_and_normal_links_get_px4s_tables_for_what_has_a_source():
    tel = FakeTelemetry()
    onboard = LinkStreams("onboard", tel.builders.__contains__)
    normal = LinkStreams("normal", tel.builders.__contains__)
    assert onboard.intervals_us[M.MAVLINK_MSG_ID_HEARTBEAT] == normal.intervals_us[M.MAVLINK_MSG_ID_HEARTBEAT] == 1_000_000
    assert onboard.intervals_us[M.MAVLINK_MSG_ID_ATTITUDE] == 10_000  # PX4 onboard: 100 Hz
    assert normal.intervals_us[M.MAVLINK_MSG_ID_ATTITUDE] == 66_667  # PX4 normal: 15 Hz
    assert onboard.intervals_us[M.MAVLINK_MSG_ID_HIGHRES_IMU] == 20_000  # 50 Hz, onboard only
    assert M.MAVLINK_MSG_ID_HIGHRES_IMU not in normal.intervals_us
    assert onboard.intervals_us[M.MAVLINK_MSG_ID_GPS_RAW_INT] == -1  # unlimited: every new fix
    assert onboard.intervals_us[M.MAVLINK_MSG_ID_SYS_STATUS] == 200_000 and normal.intervals_us[1] == 1_000_000
    # nothing without a builder is scheduled
    assert set(onboard.intervals_us) <= set(tel.builders) | {M.MAVLINK_MSG_ID_HEARTBEAT}


def test_every_px4_stream_has_a_builder_or_a_reason():
    from autopilot.mavlink.telemetry import Telemetry

    builders = Telemetry(None).builders
    for table in PX4_STREAMS.values():
        for name, hz in table.items():
            assert hz == UNLIMITED or hz > 0
            mid = message_id(name)
            assert (mid is not None and mid in builders) != (name in NO_SOURCE), name


def test_a_200_hz_stream_keeps_its_rate_on_2_ms_polls():
    s = LinkStreams("onboard", FakeTelemetry().builders.__contains__)
    s.set_interval(M.MAVLINK_MSG_ID_HIGHRES_IMU, 5000)
    # polls every 2 ms (the sensor step), as when the autopilot services its links more often
    sent = [t for t in range(0, 1_000_000, 2000) if M.MAVLINK_MSG_ID_HIGHRES_IMU in s.due(t)]
    assert len(sent) == 200
    gaps = {b - a for a, b in zip(sent, sent[1:])}
    assert gaps == {4000, 6000}  # 5 ms on average
    assert s.shortest_interval_us() == 5000


def test_interval_zero_restores_the_default_and_minus_one_stops():
    s = LinkStreams("onboard", FakeTelemetry().builders.__contains__)
    a = M.MAVLINK_MSG_ID_ATTITUDE
    s.set_interval(a, 500_000)
    assert s.interval(a) == 500_000
    s.set_interval(a, -1)
    assert a not in s.intervals_us and s.interval(a) == -1
    assert not any(a in s.due(t) for t in range(0, 1_000_000, 10_000))
    s.set_interval(a, 0)
    assert s.interval(a) == 10_000
    assert s.interval(9999) == 0  # unknown: "not available"


def test_stream_commands_reply_as_px4():
    tel = FakeTelemetry()
    svc = StreamService(tel)
    link = LinkStreams("normal", tel.builders.__contains__)
    extra = []
    r = svc.command(link, M.MAV_CMD_SET_MESSAGE_INTERVAL, (M.MAVLINK_MSG_ID_HEARTBEAT, -1, NAN, NAN, NAN, NAN, NAN), 0,
                    extra)
    assert r.result == M.MAV_RESULT_FAILED and link.intervals_us[0] == 1_000_000
    r = svc.command(link, M.MAV_CMD_SET_MESSAGE_INTERVAL, (9999, 1000, NAN, NAN, NAN, NAN, NAN), 0, extra)
    assert r.result == M.MAV_RESULT_FAILED and "9999" in r.reason
    r = svc.command(link, M.MAV_CMD_SET_MESSAGE_INTERVAL, (M.MAVLINK_MSG_ID_HIGHRES_IMU, 5000, NAN, NAN, NAN, NAN, NAN),
                    0, extra)
    assert r.result == M.MAV_RESULT_ACCEPTED and link.intervals_us[M.MAVLINK_MSG_ID_HIGHRES_IMU] == 5000
    r = svc.command(link, M.MAV_CMD_SET_MESSAGE_INTERVAL, (NAN, 5000, NAN, NAN, NAN, NAN, NAN), 0, extra)
    assert r.result == M.MAV_RESULT_DENIED
    # GET_MESSAGE_INTERVAL: the MESSAGE_INTERVAL reply goes before the ACK
    extra = []
    r = svc.command(link, M.MAV_CMD_GET_MESSAGE_INTERVAL, (M.MAVLINK_MSG_ID_HIGHRES_IMU, NAN, NAN, NAN, NAN, NAN, NAN),
                    0, extra)
    assert r.result == M.MAV_RESULT_ACCEPTED
    assert (extra[0].message_id, extra[0].interval_us) == (M.MAVLINK_MSG_ID_HIGHRES_IMU, 5000)
    # REQUEST_MESSAGE: every time, DENIED when there is nothing to send, UNSUPPORTED for component info
    for _ in range(3):
        extra = []
        r = svc.command(link, M.MAV_CMD_REQUEST_MESSAGE, (M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, *[NAN] * 6), 0, extra)
        assert r.result == M.MAV_RESULT_ACCEPTED and extra[0][1] == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION
    assert svc.command(link, M.MAV_CMD_REQUEST_MESSAGE, (M.MAVLINK_MSG_ID_HOME_POSITION, *[NAN] * 6), 0, []).result \
        == M.MAV_RESULT_DENIED
    assert svc.command(link, M.MAV_CMD_REQUEST_MESSAGE, (395, *[NAN] * 6), 0, []).result == M.MAV_RESULT_UNSUPPORTED
    assert svc.command(link, M.MAV_CMD_NAV_TAKEOFF, (NAN,) * 7, 0, []) is None  # not a stream command
