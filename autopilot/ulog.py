"""Onboard flight log in PX4's ULog format (https://docs.px4.io/main/en/dev_log/ulog_file_format.html).

One file per flight (arming to disarming), written as a stream: header, flag bits, formats,
info (`sys_name`, `ver_sw`, `ver_hw`), every parameter, then the logged topics. Topic and field
names follow PX4's uORB messages (`vehicle_attitude.q`, `vehicle_local_position.x`, ...); the arm
has two topics of its own (`end_effector_state`, `arm_joint_state`). pyulog and PX4's tools read it.
"""

from __future__ import annotations

import struct
from pathlib import Path

MAGIC = b"ULog\x01\x12\x35"
VERSION = 1

# topic -> [(type, field)], timestamp first (uint64 microseconds, the sensor clock)
TOPICS: dict[str, list[tuple[str, str]]] = {
    "vehicle_attitude": [("uint64_t", "timestamp"), ("float[4]", "q")],
    "vehicle_local_position": [("uint64_t", "timestamp"), ("float", "x"), ("float", "y"), ("float", "z"),
                               ("float", "vx"), ("float", "vy"), ("float", "vz")],
    "vehicle_attitude_setpoint": [("uint64_t", "timestamp"), ("float", "roll_body"), ("float", "pitch_body"),
                                  ("float", "yaw_body"), ("float[3]", "thrust_body")],
    "actuator_motors": [("uint64_t", "timestamp"), ("float[12]", "control")],
    "vehicle_status": [("uint64_t", "timestamp"), ("uint8_t", "nav_state"), ("uint8_t", "arming_state")],
    "end_effector_state": [("uint64_t", "timestamp"), ("float[3]", "position"), ("float[3]", "target"),
                           ("float", "position_error")],
    "arm_joint_state": [("uint64_t", "timestamp"), ("float[2]", "position"), ("float[2]", "velocity"),
                        ("float[2]", "effort")],
}
_CODES = {"uint64_t": "Q", "float": "f", "uint8_t": "B", "int32_t": "i"}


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
    def __init__(self, path: Path, start_us: int, info: dict[str, str], params: list[tuple[str, str, float]]):
        """params: (name, "float" | "int32", value)."""
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb")
        w = self._f.write
        w(MAGIC + bytes((VERSION,)) + struct.pack("<Q", start_us))
        w(_msg(b"B", bytes(16) + bytes(24)))  # compat/incompat flags, no appended data
        for name, fields in TOPICS.items():
            w(_msg(b"F", f"{name}:{''.join(f'{t} {n};' for t, n in fields)}".encode()))
        for key, val in info.items():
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
        self._f.write(_msg(b"L", struct.pack("<BQ", level, t_us) + text.encode()[:1000]))

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()


class FlightLogger:
    """The process shell's logger: opens a ULog at arming, logs at `rate_hz` of sensor time,
    closes it at disarming. Files go to `directory/flight_NNN.ulg`. `nav` names the flight mode
    (the commander's; "LOITER" for a core flown without one, as by amv-sim)."""

    NAV_STATE = {"MANUAL": 0, "ALTCTL": 1, "POSCTL": 2, "MISSION": 3, "LOITER": 4, "RTL": 5,
                 "OFFBOARD": 14, "STABILIZED": 15, "TAKEOFF": 17, "LAND": 18}

    def __init__(self, directory: Path | None, core, params, nav=lambda: "LOITER", rate_hz: float = 50.0):
        self.dir = Path(directory) if directory is not None else None
        self.core, self.params, self.nav = core, params, nav
        self.period_us = int(1e6 / rate_hz)
        self.writer: ULogWriter | None = None
        self._next_us = 0
        self.files: list[Path] = []

    def _open(self, now_us: int) -> None:
        n = 1
        while (self.dir / f"flight_{n:03d}.ulg").exists():
            n += 1
        p = self.params
        from autopilot.params import PARAM_DEFS

        params = [(d.name, d.type, p[d.name]) for d in PARAM_DEFS]
        info = {"sys_name": "AMV", "ver_sw": "amv-0.1.0", "ver_hw": "SITL_MUJOCO_PELICAN_ARM",
                "sys_os_name": "Linux", "sys_mcu": "amv-autopilot (Python)"}
        self.writer = ULogWriter(self.dir / f"flight_{n:03d}.ulg", now_us, info, params)
        self.files.append(self.writer.path)

    def after_step(self, now_us: int, out) -> None:
        if self.dir is None:
            return
        armed = self.core.armed
        if self.writer is None:
            if not armed:
                return
            self._open(now_us)
        elif not armed:
            self.close()
            return
        if now_us < self._next_us:
            return
        self._next_us = now_us + self.period_us
        w = self.writer
        bus = self.core.bus
        st = bus.state
        if st is not None:
            w.log("vehicle_attitude", now_us, *st.q_wxyz)
            w.log("vehicle_local_position", now_us, *st.pos_ned_m, *st.vel_ned_m_s)
        sp = bus.attitude_sp
        if sp is not None:
            t = sp.thrust_n / (4 * self.params["CA_ROT_TMAX_N"])
            w.log("vehicle_attitude_setpoint", now_us, sp.roll_rad, sp.pitch_rad, sp.yaw_rad, 0.0, 0.0, -t)
        w.log("actuator_motors", now_us, *out.rotor_cmd, *([float("nan")] * 8))
        w.log("vehicle_status", now_us, self.NAV_STATE.get(self.nav(), 4), 2 if armed else 1)
        ee = self.core.ee_position_ned()
        if ee is not None:
            t = bus.ee_target
            nan3 = (float("nan"),) * 3
            tgt = t.pos_ned_m if t is not None else nan3
            err = sum((a - b) ** 2 for a, b in zip(ee, tgt)) ** 0.5 if t is not None else float("nan")
            w.log("end_effector_state", now_us, *ee, *tgt, err)
        js = bus.joints
        if js is not None:
            w.log("arm_joint_state", now_us, *js.q_rad, *js.qdot_rad_s, *out.joint_tau_nm)

    def message(self, now_us: int, severity: int, text: str) -> None:
        """A logged message into the open flight's log (PX4 logs its mavlink_log texts so); none while
        disarmed, as no log is open then."""
        if self.writer is not None:
            self.writer.log_message(now_us, severity, text)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None
