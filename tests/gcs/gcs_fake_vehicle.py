"""A tiny PX4-like vehicle on a UDP socket thread, for testing `amv-gcs` without the simulator.

It sends HEARTBEAT (PX4, quadrotor, Hold) and a little telemetry to the ground station's port, serves
parameters and missions with the autopilot's own sans-IO services (ParamService, MissionServer),
and answers commands according to ``policy``: command id -> ("accept" | "deny" | "silent" |
"in_progress", optional STATUSTEXT, "before"/"after" the ACK). Everything it receives is kept in
``received`` for assertions.
"""

from __future__ import annotations

import math
import socket
import threading
import time

from autopilot.mavlink.mission_service import MissionServer
from autopilot.mavlink.param_service import ParamService
from autopilot.params import ParamStore
from mavlink_dialect import Codec, mavlink as M

HOLD = (4 << 16) | (3 << 24)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class FakeVehicle(threading.Thread):
    def __init__(self, gcs_port: int | None, sysid: int = 1, policy: dict | None = None, period_s: float = 0.1,
                 ee_error_m: float = 0.0015):
        """``gcs_port`` None: wait to be talked to (the ground station uses udpout to ``self.port``) and
        answer whoever sent last."""
        super().__init__(daemon=True)
        self.gcs = None if gcs_port is None else ("127.0.0.1", gcs_port)
        self.sysid = sysid
        self.policy = policy or {}
        self.period_s = period_s
        self.ee_error_m = ee_error_m
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.02)
        self.port = self.sock.getsockname()[1]
        self.codec = Codec(sysid, 1)
        self.params = ParamService(ParamStore(), system_id=sysid, component_id=1)
        self.missions = MissionServer(sysid, 1)
        self.received: list = []
        self.learn = gcs_port is None
        self.armed = False
        self.ee_target = [math.nan] * 3
        self._halt = threading.Event()
        self._lock = threading.Lock()
        self._t0 = time.monotonic()

    # -- helpers for tests ---------------------------------------------------------------------------
    def of_type(self, name: str) -> list:
        with self._lock:
            return [m for m in self.received if m.get_type() == name]

    def stop(self) -> None:
        self._halt.set()
        self.join(2)
        self.sock.close()

    def __enter__(self) -> "FakeVehicle":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- the vehicle -----------------------------------------------------------------------------------
    def send(self, msgs) -> None:
        if msgs and self.gcs is not None:
            try:
                self.sock.sendto(b"".join(self.codec.pack(m) for m in msgs), self.gcs)
            except OSError:
                pass

    def now_us(self) -> int:
        return int((time.monotonic() - self._t0) * 1e6)

    def telemetry(self) -> list:
        t = self.now_us()
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        target = self.ee_target
        has = all(math.isfinite(v) for v in target)
        pos = [v + (self.ee_error_m if i == 0 else 0.0) for i, v in enumerate(target)] if has else [0.3, 0, -0.1]
        return [
            M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base, HOLD,
                                        M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY, 3),
            M.MAVLink_sys_status_message(0, 0, 0, 100, 16800, 250, 87, 0, 0, 0, 0, 0, 0),
            M.MAVLink_extended_sys_state_message(0, M.MAV_LANDED_STATE_ON_GROUND),
            M.MAVLink_local_position_ned_message(t // 1000, 0.1, -0.2, -0.05, 0, 0, 0),
            M.MAVLink_attitude_message(t // 1000, 0.01, -0.02, 0.5, 0, 0, 0),
            M.MAVLink_end_effector_state_message(t, pos, [1, 0, 0, 0], target, 0.0 if has else math.nan,
                                                 0.0 if has else math.nan, self.ee_error_m if has else math.nan,
                                                 0.0 if has else math.nan, 2 if has else 0),
            M.MAVLink_arm_joint_state_message(t, 2, [0.1, -0.2, math.nan, math.nan], [0, 0, math.nan, math.nan],
                                              [0.05, -0.01, math.nan, math.nan]),
            self.missions.mission_current_message(),
        ]

    def run(self) -> None:
        next_tm = 0.0
        while not self._halt.is_set():
            now = time.monotonic()
            if now >= next_tm:
                next_tm = now + self.period_s
                self.send(self.telemetry())
            try:
                data, addr = self.sock.recvfrom(65536)
            except (socket.timeout, OSError):
                data = None
            else:
                if self.gcs is None or self.learn:
                    self.gcs, self.learn = addr, True
            if data:
                for msg in self.codec.parse(data, final=True):
                    with self._lock:
                        self.received.append(msg)
                    self.send(self.handle(msg))
            self.send(self.params.poll(self.now_us()) + self.missions.poll(self.now_us()))

    def handle(self, msg) -> list:
        mid = msg.get_msgId()
        if mid in (M.MAVLINK_MSG_ID_COMMAND_LONG, M.MAVLINK_MSG_ID_COMMAND_INT):
            if msg.target_system != self.sysid:
                return []
            return self.command(msg)
        out = self.params.handle(msg, self.now_us())
        return out or self.missions.handle(msg, self.now_us())

    def command(self, msg) -> list:
        action, text, order = (self.policy.get(msg.command, ("accept", None, "after")) + (None, "after"))[:3]
        if action == "silent":
            return []
        src = (msg.get_srcSystem(), msg.get_srcComponent())

        def ack(result, progress=0):
            return M.MAVLink_command_ack_message(msg.command, result, progress, 0, *src)

        if action == "deny":
            st = [M.MAVLink_statustext_message(M.MAV_SEVERITY_WARNING, text.encode())] if text else []
            return st + [ack(M.MAV_RESULT_DENIED)] if order == "before" else [ack(M.MAV_RESULT_DENIED)] + st
        if action == "in_progress":
            self.send([ack(M.MAV_RESULT_IN_PROGRESS, 50)])
            time.sleep(0.7)
        if msg.command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = msg.param1 == 1
        if msg.command == M.MAV_CMD_NAV_END_EFFECTOR_WAYPOINT and mid_is_long(msg):
            self.ee_target = [msg.param5, msg.param6, msg.param7]
        return [ack(M.MAV_RESULT_ACCEPTED)]


def mid_is_long(msg) -> bool:
    return msg.get_msgId() == M.MAVLINK_MSG_ID_COMMAND_LONG
