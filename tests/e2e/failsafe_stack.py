"""The two processes a user runs (`python -m sitl.main --lockstep-max`, `python -m autopilot.main`)
in lockstep over TCP, and a pymavlink ground station on the API link (UDP 14540 + I) that waits
on the vehicle's own clock (the sensor time of LOCAL_POSITION_NED / HEARTBEAT-era streams), sends
commands and MAV_CMD_INJECT_FAILURE, and keeps every STATUSTEXT. After the run the flight is judged
from the autopilot's ULogs (pyulog) and the plant's flight record (truth), as in Flight Review."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from mavlink_dialect import mavlink as M, register_with_mavutil  # noqa: E402
from mavlink_dialect.statustext import StatustextJoiner  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
ARMED = M.MAV_MODE_FLAG_SAFETY_ARMED
NAV = {"POSCTL": 2, "LOITER": 4, "RTL": 5, "DESCEND": 12, "TERMINATION": 13, "OFFBOARD": 14, "TAKEOFF": 17,
       "LAND": 18}  # PX4's nav_state
STREAM_PERIOD_S = 0.05  # a stream (MANUAL_CONTROL, offboard setpoints) at 20 Hz of vehicle time


class Gcs:
    """pymavlink on the API link: the vehicle's clock (`now_s`), its texts, its last messages."""

    def __init__(self, instance: int):
        register_with_mavutil()
        self.sysid = instance + 1
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{14540 + instance}", dialect="aerial_manipulation",
                                               source_system=245, source_component=190)
        self.texts: list[tuple[float, str]] = []  # (vehicle time s, text)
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
        if t == "STATUSTEXT":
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


@dataclass
class Stack:
    """Plant + autopilot processes of one instance, their outputs and logs under `work`."""

    instance: int
    work: Path
    faults: list[dict] = field(default_factory=list)
    payload_kg: float = 0.0
    params: dict[str, float] = field(default_factory=dict)
    procs: list[subprocess.Popen] = field(default_factory=list)
    wall0: float = field(default_factory=time.perf_counter)  # when the stack was made (its flight's wall time)

    def start(self) -> Gcs:
        scenario = self.work / "scenario.toml"
        lines = ['name = "failsafe_e2e"', "[vehicle]", 'preset = "realistic"', 'keyframe = "ground"',
                 f"payload_kg = {self.payload_kg!r}", "[sensors]", "seed = 3"]
        for f in self.faults:
            lines.append("[[faults]]")
            lines += [f"{k} = {_toml(v)}" for k, v in f.items()]
        scenario.write_text("\n".join(lines) + "\n")
        tomllib.loads(scenario.read_text())  # a typo here is the test's, not the plant's
        gcs = Gcs(self.instance)
        self._start("plant", "sitl.main", "--instance", str(self.instance), "--lockstep-max", "--scenario",
                    str(scenario), "--record", str(self.work / "plant.npy"))
        time.sleep(0.3)
        sets = [a for k, v in self.params.items() for a in ("--set", f"{k}={v:g}")]
        self._start("autopilot", "autopilot.main", "--instance", str(self.instance), "--gains", "tuned",
                    "--ulog-dir", str(self.work / "ulog"), "--params-file", str(self.work / "params.txt"),
                    "--speed-factor", "30", *sets)
        (self.work / "ulog").mkdir(exist_ok=True)
        self.gcs = gcs
        return gcs

    def _start(self, name: str, *argv: str) -> None:
        out = open(self.work / f"{name}.out", "w")
        self.procs.append(subprocess.Popen([sys.executable, "-m", *argv], cwd=REPO, stdout=out,
                                           stderr=subprocess.STDOUT))

    def alive(self) -> bool:
        return all(p.poll() is None for p in self.procs)

    def stop(self) -> None:
        if getattr(self, "gcs", None) is not None:
            self.gcs.conn.close()
        for p in reversed(self.procs):  # the autopilot first: it closes its ULog
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()

    def output(self, name: str) -> str:
        return (self.work / f"{name}.out").read_text()

    def ulogs(self) -> list[Path]:
        return sorted((self.work / "ulog").glob("*.ulg"))

    def truth(self) -> dict[str, np.ndarray]:
        """The plant's flight record: time (s) and the body's NED position and tilt (deg), truth."""
        from sitl.recording import PLANT_COLUMNS

        rows = np.load(self.work / "plant.npy")
        c = {name: rows[:, i] for i, name in enumerate(PLANT_COLUMNS)}
        qx, qy = c["quad_qx"], c["quad_qy"]
        return {"t_s": c["time_us"] * 1e-6, "pos_ned_m": np.column_stack([c["quad_n_m"], c["quad_e_m"], c["quad_d_m"]]),
                "tilt_deg": np.degrees(np.arccos(np.clip(1.0 - 2.0 * (qx ** 2 + qy ** 2), -1.0, 1.0))),
                "q_rad": np.column_stack([c["q1_rad"], c["q2_rad"]])}


def _toml(v) -> str:
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return repr(v)


@dataclass
class FlightLog:
    """One ULog as Flight Review shows it: nav_state and arming over time, the tilt of the estimated
    attitude, the motor commands, the logged messages (every STATUSTEXT while armed)."""

    path: Path

    def __post_init__(self):
        from pyulog import ULog

        u = ULog(str(self.path), ["vehicle_status", "vehicle_attitude", "actuator_motors", "vehicle_local_position"])
        st = u.get_dataset("vehicle_status").data
        self.status_t_s = st["timestamp"] * 1e-6
        self.nav_state = st["nav_state"]
        self.arming_state = st["arming_state"]
        a = u.get_dataset("vehicle_attitude").data
        self.att_t_s = a["timestamp"] * 1e-6
        self.tilt_deg = np.degrees(np.arccos(np.clip(1.0 - 2.0 * (a["q[1]"] ** 2 + a["q[2]"] ** 2), -1.0, 1.0)))
        m = u.get_dataset("actuator_motors").data
        self.motor_t_s = m["timestamp"] * 1e-6
        self.motors = np.column_stack([m[f"control[{i}]"] for i in range(4)])
        p = u.get_dataset("vehicle_local_position").data
        self.pos_t_s = p["timestamp"] * 1e-6
        self.pos_ned_m = np.column_stack([p["x"], p["y"], p["z"]])
        self.z_valid = p["z_valid"].astype(bool)
        self.messages = [(lm.timestamp * 1e-6, lm.message) for lm in u.logged_messages]

    @property
    def t0_s(self) -> float:
        return float(self.status_t_s[0])

    @property
    def t1_s(self) -> float:
        return float(self.status_t_s[-1])

    def nav_between(self, t0_s: float, t1_s: float) -> set[int]:
        sel = (self.status_t_s >= t0_s) & (self.status_t_s < t1_s)
        return {int(x) for x in self.nav_state[sel]}

    def max_tilt_deg(self, t0_s: float, t1_s: float) -> float:
        sel = (self.att_t_s >= t0_s) & (self.att_t_s < t1_s)
        return float(self.tilt_deg[sel].max())

    def said(self, prefix: str, t0_s: float = -math.inf, t1_s: float = math.inf) -> list[float]:
        return [t for t, x in self.messages if x.startswith(prefix) and t0_s <= t < t1_s]
