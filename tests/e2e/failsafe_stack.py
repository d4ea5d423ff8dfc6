"""The two processes a user runs (`python -m sitl.main --lockstep-max`, `python -m autopilot.main`)
in lockstep over TCP, and a pymavlink ground station on the API link (UDP 14540 + I) that waits
on the vehicle's own clock (the sensor time of LOCAL_POSITION_NED / HEARTBEAT-era streams), sends
commands and MAV_CMD_INJECT_FAILURE, and keeps every STATUSTEXT. After the run the flight is judged
from the autopilot's ULogs (pyulog) and the plant's flight record (truth), as in Flight Review."""

from __future__ import annotations

import math
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ground_station import Gcs  # noqa: E402 - tests/ground_station.py: the pymavlink ground station
from mavlink_dialect import mavlink as M  # noqa: E402,F401 - the tests take M from here

REPO = Path(__file__).resolve().parents[2]
NAV = {"POSCTL": 2, "LOITER": 4, "RTL": 5, "DESCEND": 12, "TERMINATION": 13, "OFFBOARD": 14, "TAKEOFF": 17,
       "LAND": 18}  # PX4's nav_state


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
