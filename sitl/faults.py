"""Physical faults on a timeline: what goes wrong with the vehicle and its world, in the plant.

A scenario file's `[[faults]]` tables (or `FaultTimeline(faults)` in code) list them; each has a
`kind`, a `time_s` and, for the ones that end, a `duration_s` (absent: to the end of the run):

| kind | keys | what the plant does |
|---|---|---|
| rotor_loss | rotor (1..4, PX4 order) | that rotor gives no thrust, whatever it is commanded |
| rotor_degradation | rotor, efficiency (0..1) | that rotor's thrust is scaled (a chipped propeller, a weak ESC) |
| servo_failure | joint (1, 2), mode = "limp" or "locked" | the servo gives no torque, or its gearbox jams the joint where it is |
| mocap_dropout | | no motion-capture samples (the markers are occluded) |
| mocap_delay | delay_s | motion-capture samples arrive that much late (the samples keep their own times) |
| gps_glitch | offset_ned_m = [n, e, d] | GPS positions jump by the offset (a multipath solution) |
| wind_gust | force_ned_n = [n, e, d] | an extra force on the body, on top of the scenario's steady wind |
| payload_drop | | the grasped payload (`[vehicle] payload_kg`) is let go |

`time_s` counts from the plant's start (`when = "start"`, the default) or from the moment the
vehicle is first airborne, 0.3 m above where it started (`when = "airborne"`), which suits runs
whose takeoff time depends on a mission script. Faults act in the plant, so the autopilot sees them
only through its sensors and its vehicle's motion, as a real one would: unlike MAV_CMD_INJECT_FAILURE
(the autopilot's own view of its sensors and outputs), they are the world's. Pure bookkeeping on
plant time; the plant, the server and the in-process runner call it.

    faults = FaultTimeline.from_tables(doc["faults"])
    faults.before_sample(plant, t_us)        # wind, payload, the jammed joint, the airborne clock
    sample = faults.sample(sample)           # motion capture and GPS as the faults make them
    rotor, tau = faults.actuators(t_us, rotor, tau)
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

from sitl.sensors import EARTH_RADIUS_M

KINDS = {
    "rotor_loss": {"rotor"},
    "rotor_degradation": {"rotor", "efficiency"},
    "servo_failure": {"joint", "mode"},
    "mocap_dropout": set(),
    "mocap_delay": {"delay_s"},
    "gps_glitch": {"offset_ned_m"},
    "wind_gust": {"force_ned_n"},
    "payload_drop": set(),
}
COMMON = {"kind", "time_s", "duration_s", "when"}
AIRBORNE_M = 0.3


class FaultError(ValueError):
    pass


@dataclass(frozen=True)
class Fault:
    kind: str
    time_s: float
    duration_s: float | None = None
    when: str = "start"
    rotor: int = 0
    efficiency: float = 1.0
    joint: int = 0
    mode: str = "limp"
    delay_s: float = 0.0
    offset_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    force_ned_n: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def describe(self) -> str:
        what = {"rotor_loss": f"rotor {self.rotor} lost", "rotor_degradation": f"rotor {self.rotor} at "
                f"{self.efficiency:.0%}", "servo_failure": f"joint {self.joint} servo {self.mode}",
                "mocap_dropout": "motion capture dropout", "mocap_delay": f"motion capture {self.delay_s:g} s late",
                "gps_glitch": f"GPS glitch {list(self.offset_ned_m)} m", "wind_gust": f"wind gust {list(self.force_ned_n)} N",
                "payload_drop": "payload dropped"}[self.kind]
        return what + (f" for {self.duration_s:g} s" if self.duration_s is not None else "")


def _num(x, where: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        raise FaultError(f"{where} must be a finite number")
    return float(x)


def _vec(x, where: str, limit: float) -> tuple[float, float, float]:
    if not isinstance(x, list) or len(x) != 3:
        raise FaultError(f"{where} must be [north, east, down]")
    v = tuple(_num(c, where) for c in x)
    if any(abs(c) > limit for c in v):
        raise FaultError(f"{where} must be within +-{limit:g}")
    return v


def parse_fault(t: dict, where: str) -> Fault:
    kind = t.get("kind")
    if kind not in KINDS:
        raise FaultError(f"{where}: kind must be one of {', '.join(KINDS)} (got {kind!r})")
    bad = set(t) - COMMON - KINDS[kind]
    if bad:
        raise FaultError(f"{where}: unknown key(s) for {kind}: {', '.join(sorted(bad))}")
    missing = KINDS[kind] - set(t) - {"mode", "efficiency"}
    if missing:
        raise FaultError(f"{where}: {kind} needs {', '.join(sorted(missing))}")
    time_s = _num(t.get("time_s", 0.0), f"{where}: time_s")
    if time_s < 0:
        raise FaultError(f"{where}: time_s must be >= 0")
    duration = t.get("duration_s")
    if duration is not None:
        duration = _num(duration, f"{where}: duration_s")
        if duration <= 0:
            raise FaultError(f"{where}: duration_s must be positive")
    when = t.get("when", "start")
    if when not in ("start", "airborne"):
        raise FaultError(f"{where}: when must be \"start\" or \"airborne\"")
    kw: dict = {}
    if "rotor" in KINDS[kind]:
        r = t["rotor"]
        if not isinstance(r, int) or isinstance(r, bool) or not 1 <= r <= 4:
            raise FaultError(f"{where}: rotor must be 1..4 (PX4's motor order)")
        kw["rotor"] = r
    if kind == "rotor_degradation":
        e = _num(t.get("efficiency", 0.5), f"{where}: efficiency")
        if not 0.0 <= e <= 1.0:
            raise FaultError(f"{where}: efficiency must be within 0..1")
        kw["efficiency"] = e
    if kind == "servo_failure":
        j, mode = t["joint"], t.get("mode", "limp")
        if not isinstance(j, int) or isinstance(j, bool) or j not in (1, 2):
            raise FaultError(f"{where}: joint must be 1 or 2")
        if mode not in ("limp", "locked"):
            raise FaultError(f"{where}: mode must be \"limp\" or \"locked\"")
        kw.update(joint=j, mode=mode)
    if kind == "mocap_delay":
        d = _num(t["delay_s"], f"{where}: delay_s")
        if not 0.0 < d <= 5.0:
            raise FaultError(f"{where}: delay_s must be within (0, 5]")
        kw["delay_s"] = d
    if kind == "gps_glitch":
        kw["offset_ned_m"] = _vec(t["offset_ned_m"], f"{where}: offset_ned_m", 10_000.0)
    if kind == "wind_gust":
        kw["force_ned_n"] = _vec(t["force_ned_n"], f"{where}: force_ned_n", 50.0)
    return Fault(kind, time_s, duration, when, **kw)


@dataclass
class FaultTimeline:
    faults: tuple[Fault, ...] = ()
    log: list[tuple[int, str]] = field(default_factory=list)  # (plant us, "fault on: ..."/"fault off: ...")

    def __post_init__(self) -> None:
        self.faults = tuple(self.faults)
        self.restart()

    def restart(self) -> None:
        """From the start again (the plant was reset and its clock starts at 0)."""
        self._airborne_us: int | None = None
        self._start_d: float | None = None
        self._on: set[int] = set()
        self._mocap_queue: deque = deque()
        self._base_wind: tuple[float, float, float] | None = None
        self._payload0: float | None = None

    @classmethod
    def from_tables(cls, tables, where: str = "scenario") -> "FaultTimeline":
        if not isinstance(tables, list):
            raise FaultError(f"{where}: [[faults]] must be an array of tables")
        return cls(tuple(parse_fault(t, f"{where}: [[faults]] #{i + 1}") for i, t in enumerate(tables)))

    def __bool__(self) -> bool:
        return bool(self.faults)

    # -- which faults are on ---------------------------------------------------------------------
    def _active(self, f: Fault, t_us: int) -> bool:
        t0 = 0 if f.when == "start" else self._airborne_us
        if t0 is None:
            return False
        start = t0 + int(round(f.time_s * 1e6))
        return t_us >= start and (f.duration_s is None or t_us < start + int(round(f.duration_s * 1e6)))

    def active(self, t_us: int, kind: str | None = None) -> list[Fault]:
        return [f for f in self.faults if (kind is None or f.kind == kind) and self._active(f, t_us)]

    # -- the plant ------------------------------------------------------------------------------
    def before_sample(self, plant, t_us: int) -> None:
        """Note when the vehicle is airborne, log faults starting and ending, set wind and payload."""
        if not self.faults:
            return
        d = plant.truth().pos_ned_m[2]
        if self._start_d is None:
            self._start_d = d
        if self._airborne_us is None and self._start_d - d > AIRBORNE_M:
            self._airborne_us = t_us
        on = {i for i, f in enumerate(self.faults) if self._active(f, t_us)}
        for i in sorted(on - self._on):
            self.log.append((t_us, f"fault on: {self.faults[i].describe()}"))
            self._started(plant, self.faults[i])
        for i in sorted(self._on - on):
            self.log.append((t_us, f"fault off: {self.faults[i].describe()}"))
            self._ended(plant, self.faults[i])
        self._on = on
        gusts = [f for f in (self.faults[i] for i in on) if f.kind == "wind_gust"]
        if gusts or self._base_wind is not None:
            if self._base_wind is None:
                self._base_wind = plant.wind_force_ned_n
            total = [self._base_wind[k] + sum(g.force_ned_n[k] for g in gusts) for k in range(3)]
            plant.set_wind_force(total)
            if not gusts:
                self._base_wind = None

    def _started(self, plant, f: Fault) -> None:
        if f.kind == "payload_drop":
            self._payload0 = plant.payload_kg
            plant.set_payload_mass(0.0)
        elif f.kind == "servo_failure" and f.mode == "locked":
            plant.lock_joint(f.joint - 1, plant.truth().q_rad[f.joint - 1])

    def _ended(self, plant, f: Fault) -> None:
        if f.kind == "payload_drop" and self._payload0 is not None:
            plant.set_payload_mass(self._payload0)  # (only if it has a duration: picked up again)
        elif f.kind == "servo_failure" and f.mode == "locked":
            plant.lock_joint(f.joint - 1, None)

    def sample(self, s):
        """The sensor sample as the faults make it (motion capture and GPS)."""
        if not self.faults:
            return s
        t = s.time_us
        if s.mocap is not None:
            delays = self.active(t, "mocap_delay")
            if delays or self._mocap_queue:
                self._mocap_queue.append((t, s.mocap))
                delay_us = int(max((f.delay_s for f in delays), default=0.0) * 1e6)
                out = None
                while self._mocap_queue and self._mocap_queue[0][0] <= t - delay_us:
                    out = self._mocap_queue.popleft()[1]
                s = s._replace(mocap=out)
            if self.active(t, "mocap_dropout"):
                s = s._replace(mocap=None)
        if s.gps is not None:
            for f in self.active(t, "gps_glitch"):
                g = s.gps
                n, e, dd = f.offset_ned_m
                lat = g.lat_deg + math.degrees(n / EARTH_RADIUS_M)
                lon = g.lon_deg + math.degrees(e / (EARTH_RADIUS_M * math.cos(math.radians(g.lat_deg))))
                s = s._replace(gps=g._replace(lat_deg=lat, lon_deg=lon, alt_msl_m=g.alt_msl_m - dd))
        return s

    def actuators(self, t_us: int, rotor_cmd, servo_tau_nm):
        """The commands as the faulty rotors and servos turn them into thrust and torque (a jammed
        joint is the plant's: `Plant.lock_joint`; its servo's torque is lost in the gearbox)."""
        if not self.faults:
            return rotor_cmd, servo_tau_nm
        rotor, tau = list(rotor_cmd), list(servo_tau_nm)
        for f in self.active(t_us):
            if f.kind == "rotor_loss":
                rotor[f.rotor - 1] = 0.0
            elif f.kind == "rotor_degradation":
                rotor[f.rotor - 1] *= f.efficiency
            elif f.kind == "servo_failure":
                tau[f.joint - 1] = 0.0
        return tuple(rotor), tuple(tau)
