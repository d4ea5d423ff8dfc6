"""A pymavlink ground station on a vehicle's API link (UDP 14540 + I), for the tests that run the
two processes: it follows the vehicle's own clock (`now_s`, from the streams' time_boot_ms), keeps
every STATUSTEXT and every HEARTBEAT (with the wall time it came), sends commands, PARAM_SET and
MAV_CMD_INJECT_FAILURE, and repeats streams (MANUAL_CONTROL, offboard setpoints) on the vehicle's
clock. Its own heartbeat can be switched off (`heartbeats = False`: a silent or lost data link)."""

from __future__ import annotations

import math
import os
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from mavlink_dialect import mavlink as M, register_with_mavutil  # noqa: E402
from mavlink_dialect.statustext import StatustextJoiner  # noqa: E402

ARMED = M.MAV_MODE_FLAG_SAFETY_ARMED
STREAM_PERIOD_S = 0.05  # a stream (MANUAL_CONTROL, offboard setpoints) at 20 Hz of vehicle time


class Gcs:
    """pymavlink on the API link: the vehicle's clock (`now_s`), its texts, its last messages."""

    def __init__(self, instance: int):
        register_with_mavutil()
        self.sysid = instance + 1
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{14540 + instance}", dialect="aerial_manipulation",
                                               source_system=245, source_component=190)
        self.texts: list[tuple[float, str]] = []  # (vehicle time s, text)
        self.beats: list[tuple[float, object]] = []  # (wall time, HEARTBEAT)
        self.acks: list[tuple[int, int]] = []  # (command, result)
        self.last: dict[str, object] = {}
        self.now_s = 0.0
        self._joiner = StatustextJoiner()
        self._hb_wall = time.monotonic()
        self.heartbeats = True  # False: the ground station goes silent (a lost data link)
        self.streams: dict[str, object] = {}  # name -> the message repeated every STREAM_PERIOD_S
        self._stream_at_s = self._hb_at_s = -1.0

    def recv(self, timeout_s: float):
        m = self.conn.recv_match(blocking=True, timeout=timeout_s)
        if m is None or m.get_srcSystem() != self.sysid:
            return None
        t = m.get_type()
        self.last[t] = m
        if hasattr(m, "time_boot_ms") and t != "SYSTEM_TIME":
            self.now_s = max(self.now_s, m.time_boot_ms * 1e-3)
        if t == "HEARTBEAT":
            self.beats.append((time.monotonic(), m))
        elif t == "STATUSTEXT":
            text = self._joiner.feed(m)
            if text is not None:
                self.texts.append((self.now_s, text))
        elif t == "COMMAND_ACK":
            self.acks.append((m.command, m.result))
        # a ground station's heartbeat, every 0.5 s of wall time or 1 s of vehicle time (lockstep runs faster)
        if self.heartbeats and (time.monotonic() - self._hb_wall > 0.5 or self.now_s - self._hb_at_s >= 1.0):
            self._hb_wall, self._hb_at_s = time.monotonic(), self.now_s
            self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        if self.streams and self.now_s - self._stream_at_s >= STREAM_PERIOD_S:  # on the vehicle's clock
            self._stream_at_s = self.now_s
            for msg in self.streams.values():
                self.conn.mav.send(msg)
        return m

    @property
    def armed(self) -> bool:
        hb = self.last.get("HEARTBEAT")
        return hb is not None and bool(hb.base_mode & ARMED)

    @property
    def mode(self) -> tuple[int, int]:
        """PX4's (main mode, sub mode) from the heartbeat's custom_mode (AUTO.LOITER: (4, 3))."""
        cm = self.last["HEARTBEAT"].custom_mode
        return (cm >> 16) & 0xFF, cm >> 24

    def until(self, cond, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.recv(0.1)
            if cond():
                return
        raise AssertionError(f"{what} not seen within {timeout_s} s (vehicle time {self.now_s:.1f} s); "
                             f"texts {[t for _, t in self.texts[-10:]]}")

    def fly_until(self, t_s: float, timeout_s: float = 60.0) -> None:
        """Wait for the vehicle's clock to reach t_s."""
        self.until(lambda: self.now_s >= t_s, timeout_s, f"vehicle time {t_s} s")

    def command(self, cmd: int, *p: float) -> int | None:
        p = list(p) + [math.nan] * (7 - len(p))
        for _ in range(5):
            self.conn.mav.command_long_send(self.sysid, 1, cmd, 0, *p)
            deadline = time.monotonic() + 1.0
            while time.monotonic() < deadline:
                m = self.recv(0.1)
                if m is not None and m.get_type() == "COMMAND_ACK" and m.command == cmd:
                    return m.result
        return None

    def set_mode(self, main: int, sub: int = 0) -> int | None:
        """MAV_CMD_DO_SET_MODE with PX4's custom mode (POSCTL (3, 0), OFFBOARD (6, 0), AUTO.LOITER (4, 3))."""
        return self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (ARMED if self.armed else 0),
                            main, sub)

    def param_set(self, name: str, value: float) -> None:
        """PARAM_SET of a REAL32 parameter, until the vehicle's PARAM_VALUE echoes the value."""
        for _ in range(5):
            self.conn.mav.param_set_send(self.sysid, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
            deadline = time.monotonic() + 1.0
            while time.monotonic() < deadline:
                m = self.recv(0.1)
                if m is not None and m.get_type() == "PARAM_VALUE" and m.param_id == name:
                    assert math.isclose(m.param_value, value, rel_tol=1e-6), (name, m.param_value)
                    return
        raise AssertionError(f"PARAM_SET {name} not echoed")

    def inject(self, unit: int, kind: int, instance: int = 0) -> None:
        assert self.command(M.MAV_CMD_INJECT_FAILURE, unit, kind, instance) == M.MAV_RESULT_ACCEPTED

    def texts_between(self, t0_s: float, t1_s: float = math.inf) -> list[str]:
        return [x for t, x in self.texts if t0_s <= t < t1_s]

    def arm_and_take_off(self) -> float:
        """Arm, take off (MIS_TAKEOFF_ALT 2 m), wait for the hover: the vehicle time it reached it."""
        self.until(lambda: "LOCAL_POSITION_NED" in self.last, 60, "a position estimate")
        self.until(lambda: self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED, 30, "arming")
        assert self.command(M.MAV_CMD_NAV_TAKEOFF) == M.MAV_RESULT_ACCEPTED
        self.until(lambda: self.last["LOCAL_POSITION_NED"].z < -1.9 and self.mode == (4, 3), 60,
                   "the hover (AUTO.LOITER) after takeoff")
        return self.now_s
