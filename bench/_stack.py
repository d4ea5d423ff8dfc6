"""A plant and an autopilot process on one vehicle instance, and a pymavlink ground station on its
API link, for the benchmarks that load or attack a running stack.

    with Stack(instance=3, lockstep_max=True) as st:
        gs = st.ground()                 # udpin 14540+I, MAVSDK's ids, heartbeat at 1 Hz
        gs.take_off(2.0)                 # arm, NAV_TAKEOFF, wait until hovering
        samples = gs.positions(10.0)     # LOCAL_POSITION_NED over 10 s of sensor time
        st.rss_mb()                      # {"plant": MB, "autopilot": MB}

Process output goes to files in a temporary folder; `tracebacks()` counts Python tracebacks in
it (an unhandled exception anywhere in either process).
"""

from __future__ import annotations

import math
import os
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

from mavlink_dialect import mavlink as M, register_with_mavutil  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
GCS_SYSID, GCS_COMPID = 245, 190


def rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return math.nan


class Stack:
    def __init__(self, instance: int, lockstep_max: bool = True, plant_args=(), autopilot_args=(),
                 start_autopilot: bool = True, autopilot_prefix=()):
        self.instance = instance
        self.autopilot_prefix = list(autopilot_prefix)  # interpreter options before `-m autopilot.main`
        self.lockstep_max = lockstep_max
        self.plant_args = list(plant_args)
        self.autopilot_args = list(autopilot_args)
        self.start_autopilot = start_autopilot
        self.dir = Path(tempfile.mkdtemp(prefix="amv-bench-"))
        self.procs: dict[str, subprocess.Popen] = {}
        self._ground: Ground | None = None

    def _start(self, name: str, argv: list[str]) -> None:
        out = open(self.dir / f"{name}.log", "w")
        self.procs[name] = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, cwd=ROOT)

    def start(self) -> "Stack":
        py, i = sys.executable, str(self.instance)
        speed = ["--lockstep-max"] if self.lockstep_max else ["--speed-factor", "1"]
        self._start("plant", [py, "-m", "sitl.main", "--instance", i, "--keyframe", "ground", "--preset", "realistic",
                              *speed, *self.plant_args])
        time.sleep(1.0)
        if self.start_autopilot:
            self._start("autopilot", [py, *self.autopilot_prefix, "-m", "autopilot.main", "--instance", i,
                                      "--params-file", str(self.dir / "params.txt"), *self.autopilot_args])
        return self

    def __enter__(self) -> "Stack":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def ground(self) -> "Ground":
        if self._ground is None:
            self._ground = Ground(self.instance)
        return self._ground

    def alive(self) -> dict[str, bool]:
        return {n: p.poll() is None for n, p in self.procs.items()}

    def rss_mb(self) -> dict[str, float]:
        return {n: rss_mb(p.pid) for n, p in self.procs.items()}

    def logs(self) -> dict[str, str]:
        return {n: (self.dir / f"{n}.log").read_text(errors="replace") for n in self.procs}

    def tracebacks(self) -> dict[str, int]:
        return {n: text.count("Traceback (most recent call last)") for n, text in self.logs().items()}

    def stop(self) -> dict[str, int | None]:
        if self._ground is not None:
            self._ground.close()
        for p in self.procs.values():
            if p.poll() is None:
                p.terminate()
        codes = {}
        for n, p in self.procs.items():
            try:
                codes[n] = p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                codes[n] = p.wait()
        return codes


class Ground:
    """A pymavlink ground station on the API link (what MAVSDK uses), with its own heartbeat."""

    def __init__(self, instance: int):
        register_with_mavutil()
        self.sysid = instance + 1
        self.conn = mavutil.mavlink_connection(f"udpin:0.0.0.0:{14540 + instance}", dialect="aerial_manipulation",
                                               source_system=GCS_SYSID, source_component=GCS_COMPID)
        self.texts: list[str] = []
        self.last: dict[str, object] = {}
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._hb = threading.Thread(target=self._heartbeat, daemon=True)
        self._hb.start()

    def _heartbeat(self) -> None:
        while not self._stop.wait(1.0):
            with self._lock:
                self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def close(self) -> None:
        self._stop.set()
        self.conn.close()

    def recv(self, timeout_s: float = 1.0):
        m = self.conn.recv_match(blocking=True, timeout=timeout_s)
        if m is not None and m.get_srcSystem() == self.sysid:
            t = m.get_type()
            self.last[t] = m
            if t == "STATUSTEXT":
                self.texts.append(m.text)
            return m
        return None

    def wait(self, msg_type: str, timeout_s: float, cond=lambda m: True):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = self.recv(0.5)
            if m is not None and m.get_type() == msg_type and cond(m):
                return m
        return None

    def command(self, cmd: int, *params: float, timeout_s: float = 5.0) -> int | None:
        p = list(params) + [0.0] * (7 - len(params))
        for _ in range(3):
            with self._lock:
                self.conn.mav.command_long_send(self.sysid, 1, cmd, 0, *p)
            ack = self.wait("COMMAND_ACK", timeout_s / 3, lambda m: m.command == cmd)
            if ack is not None:
                return ack.result
        return None

    def take_off(self, alt_m: float = 2.0, timeout_s: float = 120.0) -> None:
        if self.wait("HEARTBEAT", 60.0) is None:
            raise RuntimeError("no heartbeat from the vehicle")
        deadline = time.monotonic() + timeout_s
        while self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) != M.MAV_RESULT_ACCEPTED:
            if time.monotonic() > deadline:
                raise RuntimeError(f"arming refused: {self.texts[-3:]}")
            time.sleep(1.0)
        home = self.wait("LOCAL_POSITION_NED", 10.0)
        if self.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan) != M.MAV_RESULT_ACCEPTED:
            raise RuntimeError(f"takeoff refused: {self.texts[-3:]}")
        ok = self.wait("LOCAL_POSITION_NED", timeout_s,
                       lambda m: abs(m.z - home.z + alt_m) < 0.05 and abs(m.vz) < 0.05)
        if ok is None:
            last = self.last.get("LOCAL_POSITION_NED")
            raise RuntimeError(f"did not reach the takeoff altitude (home z {home.z:.3f}, last {last}, {self.texts[-3:]})")

    def upload_mission(self, items, timeout_s: float = 30.0) -> int:
        """Upload MISSION_ITEM_INTs given as (command, frame, params[4], x, y, z); returns MAV_MISSION_RESULT."""
        with self._lock:
            self.conn.mav.mission_count_send(self.sysid, 1, len(items), 0)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = self.recv(1.0)
            if m is None:
                continue
            if m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and m.seq < len(items):
                cmd, frame, p, x, y, z = items[m.seq]
                with self._lock:
                    self.conn.mav.mission_item_int_send(self.sysid, 1, m.seq, frame, cmd, int(m.seq == 0), 1,
                                                        *p, x, y, z, 0)
            elif m.get_type() == "MISSION_ACK":
                return m.type
        raise RuntimeError("mission upload timed out")

    def positions_raw(self, sensor_s: float, timeout_s: float = 600.0):
        """As `positions`, read off the socket with `local_positions` (the other messages skipped
        unparsed). Returns (samples, wall seconds taken)."""
        sock = self.conn.port
        sock.setblocking(True)
        sock.settimeout(0.5)
        out: list[tuple[float, float, float, float]] = []
        w0 = time.perf_counter()
        while time.perf_counter() - w0 < timeout_s:
            try:
                data = sock.recv(65536)
            except OSError:
                continue
            out += local_positions(data, self.sysid)
            if out and out[-1][0] - out[0][0] >= sensor_s:
                break
        sock.setblocking(False)
        return out, time.perf_counter() - w0

    def positions(self, sensor_s: float, timeout_s: float = 600.0) -> list[tuple[float, float, float, float]]:
        """(t_s, n, e, d) of LOCAL_POSITION_NED for `sensor_s` seconds of the vehicle's clock."""
        out: list[tuple[float, float, float, float]] = []
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = self.recv(0.5)
            if m is None or m.get_type() != "LOCAL_POSITION_NED":
                continue
            out.append((m.time_boot_ms * 1e-3, m.x, m.y, m.z))
            if out[-1][0] - out[0][0] >= sensor_s:
                break
        return out


LOCAL_POSITION_NED = struct.Struct("<I6f")


def local_positions(data: bytes, sysid: int) -> list[tuple[float, float, float, float]]:
    """(t_s, n, e, d) of every LOCAL_POSITION_NED frame in a datagram from `sysid`, read straight off
    the MAVLink 2 header (no CRC check, no other message decoded): the measuring side of a flood
    benchmark must not spend the CPU the vehicle is being measured for on the vehicle's replies."""
    out, pos, n = [], 0, len(data)
    while pos + 12 <= n:
        if data[pos] != 0xFD:
            pos += 1
            continue
        size = 12 + data[pos + 1] + (13 if data[pos + 2] & 1 else 0)
        mid = data[pos + 7] | (data[pos + 8] << 8) | (data[pos + 9] << 16)
        if mid == 32 and data[pos + 5] == sysid:
            payload = data[pos + 10:pos + 10 + data[pos + 1]].ljust(LOCAL_POSITION_NED.size, b"\0")
            t, x, y, z, *_ = LOCAL_POSITION_NED.unpack(payload[:LOCAL_POSITION_NED.size])
            out.append((t * 1e-3, x, y, z))
        pos += size
    return out


def hover_error_m(samples, ref=None) -> float:
    """Largest distance of the hover from `ref` (default: the first sample)."""
    if not samples:
        return math.nan
    r = ref or samples[0][1:]
    return max(math.dist(s[1:], r) for s in samples)
