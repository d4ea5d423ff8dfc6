"""Telemetry streams per link, as PX4 configures them, and the commands that change them. Sans-IO.

    streams = LinkStreams("onboard", available)    # one per ground link
    for msg_id in streams.due(now_us): ...          # what to build and send now
    svc = StreamService(telemetry)                 # the stream/request commands of every link
    result = svc.command(link.streams, cmd, params, now_us, extra)   # None: not one of them

The tables are PX4's (mavlink_main.cpp, configure_streams_to_default: `streams_mode_normal` for a
ground station link, `streams_mode_onboard` for an API / companion link), by stream name and rate
in Hz; UNLIMITED sends every new sample. PX4 sends a stream only while its uORB topic is
published, so a message without a source here (`NO_SOURCE`, with the reason) is never sent, as on
a PX4 without that sensor. The arm's own messages (aerial_manipulation dialect) are added per link
kind in `ARM_STREAMS`.

Commands, answered as PX4's mavlink_receiver does, for the link they came on:
- SET_MESSAGE_INTERVAL (param1 id, param2 interval us: > 0 that interval, 0 the default of the
  link's table, -1 stop): ACCEPTED, or FAILED for HEARTBEAT and for ids PX4 has no stream for.
  Applies to this link only. Intervals below 1 ms are raised to 1 ms.
- GET_MESSAGE_INTERVAL: MESSAGE_INTERVAL (interval_us -1 stopped, 0 unknown) then ACCEPTED.
- REQUEST_MESSAGE (and REQUEST_AUTOPILOT_CAPABILITIES, GET_HOME_POSITION): the message on this
  link, then ACCEPTED; DENIED when there is nothing to send yet (HOME_POSITION before home) or no
  such message; UNSUPPORTED for COMPONENT_INFORMATION / COMPONENT_METADATA / PROTOCOL_VERSION.
  A request is answered every time: these are data requests, never de-duplicated as retries.
"""

from __future__ import annotations

import heapq
import math
from typing import Callable

from mavlink_dialect import mavlink as M

from autopilot.commander import ACCEPTED, Result

UNLIMITED = -1.0
MIN_INTERVAL_US = 1000
HEARTBEAT_INTERVAL_US = 1_000_000

PX4_STREAMS: dict[str, dict[str, float]] = {
    "normal": {
        "ADSB_VEHICLE": 5.0, "ALTITUDE": 1.0, "ATTITUDE": 15.0, "ATTITUDE_QUATERNION": 10.0, "ATTITUDE_TARGET": 2.0,
        "AVAILABLE_MODES": 0.3, "BATTERY_STATUS": 0.5, "CAMERA_IMAGE_CAPTURED": UNLIMITED, "CURRENT_MODE": 0.5,
        "DISTANCE_SENSOR": 0.5, "EFI_STATUS": 2.0, "ESC_INFO": 1.0, "ESC_STATUS": 1.0, "ESTIMATOR_STATUS": 0.5,
        "EXTENDED_SYS_STATE": 1.0, "GIMBAL_DEVICE_ATTITUDE_STATUS": 5.0, "GIMBAL_DEVICE_SET_ATTITUDE": 5.0,
        "GIMBAL_MANAGER_SET_PITCHYAW": 5.0, "GIMBAL_MANAGER_STATUS": 0.5, "GLOBAL_POSITION_INT": 5.0,
        "GPS2_RAW": 1.0, "GPS_GLOBAL_ORIGIN": 1.0, "GPS_RAW_INT": 5.0, "GPS_STATUS": 1.0, "HOME_POSITION": 0.5,
        "HYGROMETER_SENSOR": 0.1, "LOCAL_POSITION_NED": 1.0, "MOUNT_ORIENTATION": 10.0,
        "NAV_CONTROLLER_OUTPUT": 1.0, "OBSTACLE_DISTANCE": 1.0, "OPEN_DRONE_ID_LOCATION": 1.0,
        "OPEN_DRONE_ID_SYSTEM": 1.0, "OPEN_DRONE_ID_ARM_STATUS": 1.0, "ORBIT_EXECUTION_STATUS": 2.0, "PING": 0.1,
        "POSITION_TARGET_GLOBAL_INT": 1.0, "POSITION_TARGET_LOCAL_NED": 1.5, "RAW_RPM": 2.0, "RC_CHANNELS": 5.0,
        "SCALED_PRESSURE": 1.0, "SERVO_OUTPUT_RAW_0": 1.0, "SYS_STATUS": 1.0, "TIME_ESTIMATE_TO_TARGET": 1.0,
        "VFR_HUD": 4.0, "VIBRATION": 0.1, "WIND_COV": 0.5, "DEBUG": 1.0, "DEBUG_FLOAT_ARRAY": 1.0,
        "DEBUG_VECT": 1.0, "NAMED_VALUE_FLOAT": 1.0, "LINK_NODE_STATUS": 1.0,
    },
    "onboard": {
        "TIMESYNC": 10.0, "CAMERA_TRIGGER": UNLIMITED, "HIGHRES_IMU": 50.0, "LOCAL_POSITION_NED": 30.0,
        "ATTITUDE": 100.0, "ALTITUDE": 10.0, "DISTANCE_SENSOR": 10.0, "ESC_INFO": 10.0, "ESC_STATUS": 10.0,
        "MOUNT_ORIENTATION": 10.0, "OBSTACLE_DISTANCE": 10.0, "ODOMETRY": 30.0, "ADSB_VEHICLE": 5.0,
        "ATTITUDE_QUATERNION": 50.0, "ATTITUDE_TARGET": 10.0, "AVAILABLE_MODES": 0.3, "BATTERY_STATUS": 0.5,
        "CAMERA_IMAGE_CAPTURED": UNLIMITED, "CURRENT_MODE": 0.5, "EFI_STATUS": 2.0, "ESTIMATOR_STATUS": 1.0,
        "EXTENDED_SYS_STATE": 5.0, "GIMBAL_DEVICE_ATTITUDE_STATUS": 5.0, "GIMBAL_DEVICE_SET_ATTITUDE": 5.0,
        "GIMBAL_MANAGER_SET_PITCHYAW": 5.0, "GIMBAL_MANAGER_STATUS": 0.5, "GLOBAL_POSITION_INT": 50.0,
        "GPS2_RAW": UNLIMITED, "GPS_GLOBAL_ORIGIN": 1.0, "GPS_RAW_INT": UNLIMITED, "GPS_STATUS": 1.0,
        "HOME_POSITION": 0.5, "HYGROMETER_SENSOR": 1.0, "NAV_CONTROLLER_OUTPUT": 10.0,
        "OPEN_DRONE_ID_LOCATION": 1.0, "OPEN_DRONE_ID_SYSTEM": 1.0, "OPEN_DRONE_ID_ARM_STATUS": 1.0,
        "OPTICAL_FLOW_RAD": 10.0, "ORBIT_EXECUTION_STATUS": 5.0, "PING": 1.0, "POSITION_TARGET_GLOBAL_INT": 10.0,
        "POSITION_TARGET_LOCAL_NED": 10.0, "RAW_RPM": 5.0, "RC_CHANNELS": 20.0, "SCALED_PRESSURE": 1.0,
        "SERVO_OUTPUT_RAW_0": 10.0, "SYS_STATUS": 5.0, "SYSTEM_TIME": 1.0, "TIME_ESTIMATE_TO_TARGET": 1.0,
        "VFR_HUD": 10.0, "VIBRATION": 0.5, "WIND_COV": 10.0, "DEBUG": 10.0, "DEBUG_FLOAT_ARRAY": 10.0,
        "DEBUG_VECT": 10.0, "NAMED_VALUE_FLOAT": 10.0, "LINK_NODE_STATUS": 1.0,
    },
}
# PX4's mission manager sends MISSION_CURRENT at 1 Hz on every link (not a configured stream).
MISSION_STREAMS = {"MISSION_CURRENT": 1.0}
ARM_STREAMS: dict[str, dict[str, float]] = {
    "normal": {"END_EFFECTOR_STATE": 2.0, "ARM_JOINT_STATE": 2.0},
    "onboard": {"END_EFFECTOR_STATE": 10.0, "ARM_JOINT_STATE": 10.0},
}

_NO = "no {} on this vehicle"
NO_SOURCE: dict[str, str] = {
    "ADSB_VEHICLE": _NO.format("ADS-B receiver"), "CAMERA_IMAGE_CAPTURED": _NO.format("camera"),
    "CAMERA_TRIGGER": _NO.format("camera"), "DISTANCE_SENSOR": _NO.format("distance sensor"),
    "EFI_STATUS": _NO.format("engine"), "ESC_INFO": _NO.format("ESC telemetry"),
    "ESC_STATUS": _NO.format("ESC telemetry"), "GIMBAL_DEVICE_ATTITUDE_STATUS": _NO.format("gimbal"),
    "GIMBAL_DEVICE_SET_ATTITUDE": _NO.format("gimbal"), "GIMBAL_MANAGER_SET_PITCHYAW": _NO.format("gimbal"),
    "GIMBAL_MANAGER_STATUS": _NO.format("gimbal"), "MOUNT_ORIENTATION": _NO.format("gimbal"),
    "GPS2_RAW": _NO.format("second GPS"), "GPS_STATUS": _NO.format("per-satellite GPS information"),
    "HYGROMETER_SENSOR": _NO.format("hygrometer"), "OBSTACLE_DISTANCE": _NO.format("obstacle sensor"),
    "OPEN_DRONE_ID_LOCATION": _NO.format("Remote ID module"), "OPEN_DRONE_ID_SYSTEM": _NO.format("Remote ID module"),
    "OPEN_DRONE_ID_ARM_STATUS": _NO.format("Remote ID module"), "OPTICAL_FLOW_RAD": _NO.format("flow sensor"),
    "ORBIT_EXECUTION_STATUS": "no orbit mode", "RAW_RPM": _NO.format("RPM sensor"),
    "RC_CHANNELS": _NO.format("RC receiver"), "TIME_ESTIMATE_TO_TARGET": "no RTL time estimator",
    "NAV_CONTROLLER_OUTPUT": "no fixed-wing navigation controller (PX4 multicopters leave it empty)",
    "VIBRATION": "no vibration metrics computed", "WIND_COV": "no wind estimate",
    "DEBUG": "no debug publisher", "DEBUG_FLOAT_ARRAY": "no debug publisher", "DEBUG_VECT": "no debug publisher",
    "NAMED_VALUE_FLOAT": "no debug publisher",
    "AVAILABLE_MODES": "not in pymavlink's common dialect", "CURRENT_MODE": "not in pymavlink's common dialect",
    "LINK_NODE_STATUS": "not in pymavlink's common dialect",
}
_STREAM_MESSAGE = {"SERVO_OUTPUT_RAW_0": "SERVO_OUTPUT_RAW"}  # PX4 stream name -> message name


def message_id(stream_name: str) -> int | None:
    return getattr(M, "MAVLINK_MSG_ID_" + _STREAM_MESSAGE.get(stream_name, stream_name), None)


def _interval_us(hz: float) -> int:
    return -1 if hz == UNLIMITED else max(MIN_INTERVAL_US, int(round(1e6 / hz)))


def default_intervals(profile: str, available: Callable[[int], bool]) -> dict[int, int]:
    """{msg id: interval us (-1 every new sample)} of a link kind, for the messages with a source."""
    out = {M.MAVLINK_MSG_ID_HEARTBEAT: HEARTBEAT_INTERVAL_US}
    for table in (PX4_STREAMS[profile], MISSION_STREAMS, ARM_STREAMS[profile]):
        for name, hz in table.items():
            mid = message_id(name)
            if mid is not None and name not in NO_SOURCE and available(mid):
                out[mid] = _interval_us(hz)
    return out


KNOWN_STREAMS: frozenset[int] = frozenset(
    mid for t in (*PX4_STREAMS.values(), MISSION_STREAMS, *ARM_STREAMS.values()) for n in t
    if (mid := message_id(n)) is not None)


class LinkStreams:
    """The streams of one link: intervals, due times, the last sample sent of unlimited streams."""

    def __init__(self, profile: str, available: Callable[[int], bool]):
        self.profile = profile
        self.defaults = default_intervals(profile, available)
        self.intervals_us: dict[int, int] = dict(self.defaults)
        self.next_due_us: dict[int, int] = {}
        self.last_sample: dict[int, object] = {}  # unlimited streams: stamp of the last sample sent
        self._heap: list[tuple[int, int]] | None = None  # (due us, id) of the interval streams
        self._unlimited: list[int] = []
        self._shortest_us: int | None = None  # shortest_interval_us() until an interval changes

    def set_interval(self, msg_id: int, interval_us: float) -> None:
        if interval_us < 0:
            self.intervals_us.pop(msg_id, None)
        elif interval_us == 0:
            if msg_id in self.defaults:
                self.intervals_us[msg_id] = self.defaults[msg_id]
            else:
                self.intervals_us.pop(msg_id, None)
        else:
            self.intervals_us[msg_id] = max(MIN_INTERVAL_US, int(interval_us))
        self.next_due_us.pop(msg_id, None)
        self._heap = None
        self._shortest_us = None

    def restart(self) -> None:
        """The vehicle's clock started again: every stream is due at the next poll."""
        self.next_due_us.clear()
        self.last_sample.clear()
        self._heap = None

    def interval(self, msg_id: int) -> int:
        """MESSAGE_INTERVAL.interval_us: the interval, -1 stopped (PX4 reports 0 for unknown ids)."""
        iv = self.intervals_us.get(msg_id)
        if iv is not None:
            return iv if iv > 0 else 0
        return -1 if msg_id in KNOWN_STREAMS else 0

    def due(self, now_us: int) -> list[int]:
        """The streams to send now. A stream keeps its mean interval (due + interval), resyncs
        after a gap; unlimited streams are offered at every poll (the sender skips old samples).
        A heap of due times keeps a poll with little due cheap."""
        if self._heap is None:
            nd = self.next_due_us
            self._unlimited = [m for m, iv in self.intervals_us.items() if iv < 0]
            self._heap = [(nd.get(m, now_us), m) for m, iv in self.intervals_us.items() if iv > 0]
            heapq.heapify(self._heap)
        out = list(self._unlimited)
        h = self._heap
        while h and h[0][0] <= now_us:
            due, mid = h[0]
            iv = self.intervals_us[mid]
            nxt = (now_us if now_us - due > iv else due) + iv
            self.next_due_us[mid] = nxt
            heapq.heapreplace(h, (nxt, mid))
            out.append(mid)
        return out

    def shortest_interval_us(self) -> int:
        """Asked at every poll; computed again only after set_interval."""
        if self._shortest_us is None:
            ivs = [iv for iv in self.intervals_us.values() if iv > 0]
            self._shortest_us = min(ivs) if ivs else HEARTBEAT_INTERVAL_US
        return self._shortest_us


class StreamService:
    """SET/GET_MESSAGE_INTERVAL and the message requests, for the link a command came on."""

    COMMANDS = frozenset((M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAV_CMD_REQUEST_MESSAGE,
                          M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, M.MAV_CMD_GET_HOME_POSITION))
    UNSUPPORTED_REQUESTS = frozenset((395, 397, 300))  # COMPONENT_INFORMATION, COMPONENT_METADATA, PROTOCOL_VERSION

    def __init__(self, telemetry):
        self.telemetry = telemetry

    def command(self, streams: LinkStreams, cmd: int, p: tuple, now_us: int, extra: list) -> Result | None:
        if cmd not in self.COMMANDS:
            return None
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(streams, p[0], p[1])
        if cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            if not math.isfinite(p[0]):
                return Result(M.MAV_RESULT_DENIED, "get message interval: non-finite id")
            mid = int(round(p[0]))
            extra.append(M.MAVLink_message_interval_message(message_id=mid, interval_us=streams.interval(mid)))
            return ACCEPTED
        if cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return self.request(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, now_us, extra)
        if cmd == M.MAV_CMD_GET_HOME_POSITION:
            return self.request(M.MAVLINK_MSG_ID_HOME_POSITION, now_us, extra)
        return self.request(p[0], now_us, extra)

    def _set_interval(self, streams: LinkStreams, msg_id: float, interval: float) -> Result:
        if not (math.isfinite(msg_id) and math.isfinite(interval)):
            return Result(M.MAV_RESULT_DENIED, "set message interval: non-finite parameters")
        mid = int(round(msg_id))
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            return Result(M.MAV_RESULT_FAILED, "set message interval: HEARTBEAT is always 1 Hz")
        if mid not in KNOWN_STREAMS and mid not in self.telemetry.builders:
            return Result(M.MAV_RESULT_FAILED, f"set message interval: no stream for message {mid}")
        streams.set_interval(mid, interval)
        return ACCEPTED

    def request(self, msg_id: float, now_us: int, extra: list) -> Result:
        if not math.isfinite(msg_id):
            return Result(M.MAV_RESULT_DENIED, "request message: non-finite id")
        mid = int(round(msg_id))
        if mid in self.UNSUPPORTED_REQUESTS:
            return Result(M.MAV_RESULT_UNSUPPORTED, "")
        msg = self.telemetry.build(mid, now_us)
        if msg is None:
            return Result(M.MAV_RESULT_DENIED, "" if mid == M.MAVLINK_MSG_ID_HOME_POSITION else
                          f"request message: {mid} not available")
        extra.append(msg)
        return ACCEPTED
