"""An in-process vehicle with a real plant and no sockets, talked to as a ground station would.

    sim = Sim("ground")                 # MuJoCo plant at keyframe `ground`, Vehicle("tuned", "estimated")
    sim = Sim("ground", faults=[Fault("rotor_loss", 3.0, rotor=2)])   # with physical faults (sitl/faults.py)
    sim.send(msg)                       # a ground-station message (Codec(245, 190), MAVSDK's ids) into a link
    sim.fly(2.0)                        # 2 s of sensor clock: plant -> core -> plant, ground.poll every 10 ms
    sim.replies("COMMAND_ACK")          # what came back, parsed by the ground station's codec
    ack = sim.command(400, 1)           # COMMAND_LONG, stepped until its COMMAND_ACK arrives

The sensor clock is fake and exact: step k is at k * 2 ms. Every sample is fed to the core exactly as the
autopilot process does (through the vehicle's failure injection: IMU, magnetometer, barometer, GPS also to
`Vehicle.on_gps`, motion capture, joints), then `before_step`, `core.step`, `plant.apply` (the commands after
failure injection), `plant.advance`; the ground links are polled every 10 ms (more often when a stream asks). Both ground links exist: "api" (the
"onboard" stream profile MAVSDK gets on 14540) and "gcs" (the "normal" profile QGC gets on 14550).

Tests reach all of this through fixtures only (`ground_sim`, `flying_sim`, `air_sim`, `make_sim`, `sim_factory`,
`replies_text`, `bad_input_table`): no test module imports this file, so another conftest.py elsewhere
in the repository cannot shadow it.

`bad_input_table` (session fixture) collects rows for docs/bad_input.md; with GROUND_BAD_INPUT_TABLE=path
the markdown table is written there at the end of the session.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass

import pytest

from mavlink_dialect import Codec, mavlink as M
from mavlink_dialect.statustext import StatustextJoiner

from autopilot.params import ParamStore
from autopilot.vehicle import Vehicle
from sitl.faults import FaultTimeline
from sitl.plant import Plant

NAN = float("nan")
GCS_SYSID, GCS_COMPID = 245, 190  # MAVSDK's defaults

RESULT_NAMES = {v: k.removeprefix("MAV_RESULT_") for k, v in vars(M).items()
                if k.startswith("MAV_RESULT_") and isinstance(v, int) and k != "MAV_RESULT_ENUM_END"}
MISSION_RESULT_NAMES = {v: k.removeprefix("MAV_MISSION_") for k, v in vars(M).items()
                        if k.startswith("MAV_MISSION_") and isinstance(v, int)
                        and not k.startswith(("MAV_MISSION_TYPE", "MAV_MISSION_STATE"))
                        and k != "MAV_MISSION_RESULT_ENUM_END"}
LANDED_NAMES = {0: "UNDEFINED", 1: "ON_GROUND", 2: "IN_AIR", 3: "TAKEOFF", 4: "LANDING"}


def int32_wire(value: int) -> float:
    """PX4's bytewise INT32 parameter encoding (the int's bytes read as the float field)."""
    return struct.unpack("<f", struct.pack("<i", int(value)))[0]


class FlightWatch:
    """What a flight log is judged by, from every physics step: the largest tilt of the real vehicle
    (the truth's body z axis against the vertical) and of the attitude setpoint (what PX4's
    MPC_TILTMAX_AIR truncates), the longest run of steps with the mixer saturated (a rotor at 0 or
    1; armed and not idling), and that run's length in seconds."""

    def __init__(self, step_us: int):
        self.step_s = step_us * 1e-6
        self.reset()

    def reset(self) -> None:
        self.min_cos_tilt = 1.0
        self.min_cos_sp_tilt = 1.0
        self._run = 0
        self.longest_run = 0

    def sample(self, truth, out, armed: bool, sp=None, idle: bool = False) -> None:
        if not armed:
            self._run = 0
            return
        if sp is not None and not idle:
            import math
            c = math.cos(sp.roll_rad) * math.cos(sp.pitch_rad)
            if c < self.min_cos_sp_tilt:
                self.min_cos_sp_tilt = c
        q = truth.q_wxyz
        c = 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2])
        if c < self.min_cos_tilt:
            self.min_cos_tilt = c
        if out.saturated:
            self._run += 1
            if self._run > self.longest_run:
                self.longest_run = self._run
        else:
            self._run = 0

    @property
    def max_tilt_deg(self) -> float:
        import math
        return math.degrees(math.acos(max(-1.0, min(1.0, self.min_cos_tilt))))

    @property
    def max_setpoint_tilt_deg(self) -> float:
        import math
        return math.degrees(math.acos(max(-1.0, min(1.0, self.min_cos_sp_tilt))))

    @property
    def longest_saturation_s(self) -> float:
        return self.longest_run * self.step_s


@dataclass
class Rx:
    t_us: int
    link: str
    msg: object

    @property
    def type(self) -> str:
        return self.msg.get_type()


class Sim:
    def __init__(self, keyframe: str = "ground", in_air: bool = False, overrides: dict | None = None,
                 log_dir=None, sensors=None, raise_m: float = 0.0, faults=(), payload_kg: float = 0.0):
        self.plant = Plant("realistic", seed=0, **({"sensors": sensors} if sensors is not None else {}))
        if payload_kg:
            self.plant.set_payload_mass(payload_kg)
        self.plant.reset(keyframe)
        if raise_m:  # start that much higher (the keyframe's pose and velocity, far from the ground)
            import mujoco
            self.plant.data.qpos[2] += raise_m
            mujoco.mj_forward(self.plant.model, self.plant.data)
        self.faults = FaultTimeline(tuple(faults))  # physical faults in the plant (sitl/faults.py)
        self.params = ParamStore("tuned", overrides)
        self.vehicle = Vehicle(self.params, "estimated", system_id=1, log_dir=log_dir)
        self.core = self.vehicle.core
        self.commander = self.vehicle.commander
        self.ground = self.vehicle.ground
        if in_air:
            self.commander.arm_in_air()  # the launcher's --scenario start: armed and flying at the keyframe
        self.links = {"api": self.ground.add_link("api", "onboard"), "gcs": self.ground.add_link("gcs", "normal")}
        self.clients = {name: Codec(GCS_SYSID, GCS_COMPID) for name in self.links}
        self.other_clients: dict[tuple, Codec] = {}
        self.k = 0
        self.log: list[Rx] = []
        self.last_sample = None
        self.step_us = self.plant.step_us
        self.next_poll_us = 0
        self.watch = FlightWatch(self.step_us)

    # -- the clock ---------------------------------------------------------------------------
    @property
    def now_us(self) -> int:
        return self.k * self.step_us

    def step(self, n: int = 1) -> None:
        core, v, plant = self.core, self.vehicle, self.plant
        fail = v.failures  # injected failures act between plant and core, as on the sim link
        for _ in range(n):
            t = self.k * self.step_us
            faults = self.faults
            if faults:
                faults.before_sample(plant, t)
            s = plant.sample()
            if faults:
                s = faults.sample(s)
            fail.imu(core, t, s.imu.accel_frd_m_s2, s.imu.gyro_frd_rad_s)
            if s.mag:
                fail.mag(core, t, s.mag.mag_frd_gauss)
            if s.baro:
                fail.baro(core, t, s.baro.pressure_hpa, s.baro.temperature_degc)
            if s.gps:
                g = s.gps
                fix = fail.gps(t, g.lat_deg, g.lon_deg, g.alt_msl_m, g.vel_ned_m_s)
                if fix is not None:
                    core.on_gps(t, fix[0], fix[1], fix[2], fix[3:])
                    v.on_gps(fix[0], fix[1], fix[2], fix[3:], g.eph_m, g.epv_m, g.fix_type, g.satellites)
            if s.mocap:
                fail.mocap(core, t, s.mocap.pos_ned_m, s.mocap.q_wxyz)
            if s.joints:
                core.on_joints(t, s.joints.q_rad, s.joints.qdot_rad_s)
            v.before_step(t)
            out = core.step(t)
            plant.apply(*self.faults.actuators(t, *fail.outputs(t, out.rotor_cmd, out.joint_tau_nm)))
            plant.advance()
            self.last_sample = s
            self.watch.sample(s.truth, out, out.armed, core.bus.attitude_sp, core.idle)
            if t >= self.next_poll_us:  # as the autopilot process: every 10 ms, or faster for fast streams
                self.poll(t)
                period = self.ground.poll_interval_us()
                nxt = self.next_poll_us + period
                self.next_poll_us = nxt if nxt > t else t + period
            self.k += 1

    def poll(self, t: int) -> None:
        for link, data in self.ground.poll(t).items():
            for m in self.clients[link.name].parse(data, final=True):
                self.log.append(Rx(t, link.name, m))

    def fly(self, seconds: float, until=None, every_s: float = 0.02, hook=None) -> bool:
        """Run `seconds` of sensor clock; with `until`, stop as soon as until() is true (checked every
        `every_s`) and return whether it became true. `hook(sim)` runs at each check."""
        end = self.now_us + int(seconds * 1e6)
        chunk = max(1, int(every_s * 1e6) // self.step_us)
        while self.now_us < end:
            self.step(min(chunk, max(1, (end - self.now_us) // self.step_us)))
            if hook is not None:
                hook(self)
            if until is not None and until():
                return True
        return until is None

    # -- the ground station ------------------------------------------------------------------
    def pack(self, msg, link: str = "api", sysid: int = GCS_SYSID, compid: int = GCS_COMPID) -> bytes:
        if (sysid, compid) == (GCS_SYSID, GCS_COMPID):
            codec = self.clients[link]
        else:
            codec = self.other_clients.setdefault((sysid, compid, link), Codec(sysid, compid))
        return codec.pack(msg)

    def send(self, msg, link: str = "api", sysid: int = GCS_SYSID, compid: int = GCS_COMPID) -> int:
        """Deliver one message (as one datagram) at the current time; returns the log index after which
        its replies appear."""
        mark = len(self.log)
        self.ground.receive(self.links[link], self.pack(msg, link, sysid, compid), self.now_us)
        return mark

    def send_raw(self, data: bytes, link: str = "api") -> int:
        mark = len(self.log)
        self.ground.receive(self.links[link], data, self.now_us)
        return mark

    def replies(self, type_: str | None = None, since: int = 0, link: str | None = "api") -> list:
        return [r.msg for r in self.log[since:] if (type_ is None or r.type == type_)
                and (link is None or r.link == link)]

    def rx(self, type_: str | None = None, since: int = 0, link: str | None = "api") -> list[Rx]:
        return [r for r in self.log[since:] if (type_ is None or r.type == type_) and (link is None or r.link == link)]

    def rate_hz(self, type_: str, link: str, t_from_us: int, t_to_us: int) -> float:
        """How many `type_` messages per second arrived on `link` in [t_from, t_to)."""
        n = sum(1 for r in self.log if r.link == link and r.type == type_ and t_from_us <= r.t_us < t_to_us)
        return n / ((t_to_us - t_from_us) * 1e-6)

    def texts(self, since: int = 0, link: str = "api") -> list[str]:
        """The STATUSTEXTs, long ones joined from their MAVLink 2 chunks (same id, ended by a short one)."""
        joiner = StatustextJoiner()
        texts = (joiner.feed(m) for m in self.replies("STATUSTEXT", since, link))
        return [t for t in texts if t is not None]

    def mark(self) -> int:
        return len(self.log)

    def command_long(self, cmd: int, *params: float, target=(1, 1), confirmation: int = 0):
        p = list(params) + [NAN] * (7 - len(params))
        return M.MAVLink_command_long_message(target[0], target[1], cmd, confirmation, *p)

    @staticmethod
    def command_int_msg(cmd: int, frame: int, p1=NAN, p2=NAN, p3=NAN, p4=NAN, x=0, y=0, z=NAN, target=(1, 1)):
        return M.MAVLink_command_int_message(target[0], target[1], frame, cmd, 0, 0, p1, p2, p3, p4, x, y, z)

    def wait_ack(self, cmd: int, since: int, timeout_s: float = 0.1, link: str = "api"):
        def acks():
            return [m for m in self.replies("COMMAND_ACK", since, link) if m.command == cmd]
        self.fly(timeout_s, until=lambda: bool(acks()), every_s=0.01)
        got = acks()
        return got[0] if got else None

    def command(self, cmd: int, *params: float, link: str = "api", target=(1, 1), timeout_s: float = 0.1):
        """COMMAND_LONG (unused params NaN, as MAVSDK sends for PX4); steps until the ACK (or None)."""
        mark = self.send(self.command_long(cmd, *params, target=target), link)
        return self.wait_ack(cmd, mark, timeout_s, link)

    def command_int(self, cmd: int, frame: int, p1=NAN, p2=NAN, p3=NAN, p4=NAN, x=0, y=0, z=NAN,
                    link: str = "api", timeout_s: float = 0.1):
        mark = self.send(self.command_int_msg(cmd, frame, p1, p2, p3, p4, x, y, z), link)
        return self.wait_ack(cmd, mark, timeout_s, link)

    def set_mode(self, main: int, sub: int = 0):
        return self.command(M.MAV_CMD_DO_SET_MODE, 1 + (128 if self.commander.armed else 0), main, sub)

    def gcs_heartbeat(self, link: str = "api") -> None:
        self.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3), link)

    def param_set(self, name: str, value: float, ptype: int = M.MAV_PARAM_TYPE_REAL32, link: str = "api"):
        wire = int32_wire(int(value)) if ptype == M.MAV_PARAM_TYPE_INT32 else float(value)
        mark = self.send(M.MAVLink_param_set_message(1, 1, name.encode(), wire, ptype), link)
        self.fly(0.03)
        return mark

    # -- the vehicle as the tests see it -----------------------------------------------------
    @property
    def state(self):
        return self.core.bus.state

    @property
    def pos(self) -> tuple[float, float, float]:
        return tuple(self.core.bus.state.pos_ned_m)

    @property
    def truth(self):
        return self.last_sample.truth

    @property
    def truth_pos(self) -> tuple[float, float, float]:
        return tuple(self.last_sample.truth.pos_ned_m)

    @property
    def home(self):
        return self.commander.home

    def height(self) -> float:
        """Estimated height above home (m, up)."""
        return self.home[2] - self.pos[2]

    @property
    def nav(self) -> str:
        return self.commander.nav

    @property
    def armed(self) -> bool:
        return self.commander.armed

    def heartbeat(self, since: int = 0, link: str = "api"):
        hb = self.replies("HEARTBEAT", since, link)
        return hb[-1] if hb else None

    def last(self, type_: str, link: str = "api"):
        for r in reversed(self.log):
            if r.type == type_ and r.link == link:
                return r.msg
        return None

    def ee(self) -> tuple[float, float, float]:
        return self.commander.ee_position()

    def snapshot(self) -> dict:
        return {"armed": self.armed, "nav": self.nav, "landed_state": self.commander.landed_state,
                "pos": self.pos, "ee_target": self.core.bus.ee_target,
                "trajectory_setpoint": self.core.bus.trajectory_setpoint,
                "mission": list(self.vehicle.missions.items(0))}

    def describe(self) -> str:
        """The vehicle's state in a table cell."""
        st = "armed" if self.armed else "disarmed"
        h = round(self.height(), 2) + 0.0  # no "-0.00"
        return f"{st}, {self.nav}, {LANDED_NAMES.get(self.commander.landed_state, '?')}, h={h:.2f} m"

    def takeoff(self, stow_wait_s: float = 1.0, settle_s: float = 1.0, timeout_s: float = 8.0) -> None:
        """Arm, wait `stow_wait_s` (the arm swings to its stowed pose), take off to MIS_TAKEOFF_ALT as
        MAVSDK does (all params NaN); ends hovering in LOITER `settle_s` after the climb.

        The wait is there because of a bug pinned in test_ground_commands.py: a takeoff right after
        arming loses the stow target and flies with the arm where it lay on the ground."""
        ack = self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
        self.fly(stow_wait_s)
        ack = self.command(M.MAV_CMD_NAV_TAKEOFF)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
        assert self.fly(timeout_s, until=lambda: self.nav == "LOITER"), self.nav
        self.fly(settle_s)

    # -- missions ----------------------------------------------------------------------------
    @staticmethod
    def item(seq: int, frame: int, command: int, p1=NAN, p2=NAN, p3=NAN, p4=NAN, x: int = 0, y: int = 0,
             z: float = 0.0, current: int = 0, mission_type: int = 0, target=(1, 1)):
        return M.MAVLink_mission_item_int_message(target[0], target[1], seq, frame, command, current, 1,
                                                  p1, p2, p3, p4, x, y, z, mission_type)

    def upload(self, items: list, count: int | None = None, timeout_s: float = 2.0):
        """Upload as MAVSDK's transfer client does: MISSION_COUNT, then each item the vehicle requests.
        Returns the final MISSION_ACK (None on timeout); sim.upload_mark is where the replies start."""
        n = len(items) if count is None else count
        mark = self.send(M.MAVLink_mission_count_message(1, 1, n, 0))
        self.upload_mark = mark
        seen = mark
        end = self.now_us + int(timeout_s * 1e6)
        while self.now_us < end:
            self.step(5)
            new = self.log[seen:]
            seen = len(self.log)
            for r in new:
                if r.link != "api":
                    continue
                if r.type == "MISSION_ACK":
                    return r.msg
                if r.type == "MISSION_REQUEST_INT" and 0 <= r.msg.seq < len(items):
                    self.send(items[r.msg.seq])
        return None


def describe_replies(sim: Sim, since: int, link: str = "api") -> str:
    """The replies after `since`, telemetry streams left out, in a table cell."""
    skip = {"HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED",
            "ATTITUDE", "ATTITUDE_QUATERNION", "GPS_RAW_INT", "BATTERY_STATUS", "HOME_POSITION", "ALTITUDE",
            "VFR_HUD", "ESTIMATOR_STATUS", "SYSTEM_TIME", "MISSION_CURRENT", "END_EFFECTOR_STATE",
            "ARM_JOINT_STATE", "HIGHRES_IMU", "ODOMETRY", "ATTITUDE_TARGET",
            "POSITION_TARGET_LOCAL_NED", "POSITION_TARGET_GLOBAL_INT", "SCALED_PRESSURE", "SERVO_OUTPUT_RAW",
            "GPS_GLOBAL_ORIGIN", "TIMESYNC"}
    parts: list[str] = []
    chunks: dict[int, list[str]] = {}
    for m in sim.replies(None, since, link):
        t = m.get_type()
        if t in skip or (t == "PING" and m.target_system == 0):  # the vehicle's own PING requests
            continue
        if t == "STATUSTEXT" and m.id:  # a long text in MAVLink 2 chunks: one entry when complete
            chunks.setdefault(m.id, []).append(m.text)
            if len(m.text) == 50:
                continue
            text = "".join(chunks.pop(m.id))
        else:
            text = getattr(m, "text", "")
        if t == "COMMAND_ACK":
            s = f"COMMAND_ACK {RESULT_NAMES.get(m.result, m.result)}"
        elif t == "MISSION_ACK":
            s = f"MISSION_ACK {MISSION_RESULT_NAMES.get(m.type, m.type)}"
        elif t == "STATUSTEXT":
            s = f'STATUSTEXT "{text}"'
        elif t == "PARAM_ERROR":
            s = f"PARAM_ERROR {m.error}"
        elif t == "PARAM_VALUE":
            s = f"PARAM_VALUE {m.param_id}={m.param_value:g}"
        elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            s = f"{t} {m.seq}"
        else:
            s = t
        if not parts or parts[-1].split(" ×")[0] != s:
            parts.append(s)
        else:
            head, _, n = parts[-1].partition(" ×")
            parts[-1] = f"{head} ×{int(n or 1) + 1}"
    return ", ".join(parts) if parts else "nothing"


@pytest.fixture
def make_sim():
    """Sim(keyframe, in_air, overrides) for tests that need to start from something else."""
    return Sim


@pytest.fixture(scope="session")
def sim_factory():
    """The same as make_sim, for module-scoped fixtures (one flight shared by a module's tests)."""
    return Sim


@pytest.fixture
def replies_text():
    """describe_replies(sim, since, link): the non-telemetry replies as one line."""
    return describe_replies


@pytest.fixture
def ground_sim() -> Sim:
    """On the ground, disarmed, 0.5 s after boot (estimate valid, GPS origin and home set)."""
    sim = Sim("ground")
    sim.fly(0.5)
    return sim


@pytest.fixture
def flying_sim() -> Sim:
    """Took off from the ground as MAVSDK's arm() + takeoff() (1 s apart), hovering 2 m above home in
    LOITER with the arm stowed."""
    sim = Sim("ground")
    sim.fly(0.5)
    sim.takeoff()
    return sim


@pytest.fixture
def air_sim() -> Sim:
    """Armed and hovering at the `hover` keyframe (the launcher's in-air start), 1 s settled, LOITER."""
    sim = Sim("hover", in_air=True)
    sim.fly(1.0)
    return sim


class BadInputTable:
    def __init__(self):
        self.rows: list[tuple[str, str, str]] = []

    def add(self, tried: str, reply: str, after: str) -> None:
        self.rows.append((tried, reply, after))

    def markdown(self) -> str:
        lines = ["| bad input tried | reply seen | vehicle afterwards |", "|---|---|---|"]
        for row in self.rows:
            lines.append("| " + " | ".join(c.replace("|", "\\|") for c in row) + " |")
        return "\n".join(lines) + "\n"


@pytest.fixture(scope="session")
def bad_input_table():
    table = BadInputTable()
    yield table
    path = os.environ.get("GROUND_BAD_INPUT_TABLE")
    if path and table.rows:
        with open(path, "w", encoding="utf-8") as f:
            f.write(table.markdown())
