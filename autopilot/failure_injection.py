"""Failure injection as PX4 SITL does it: MAV_CMD_INJECT_FAILURE, applied on the simulator link.

    failures = FailureInjector(params)
    result = failures.inject(unit, type, instance, now_us)     # the command's params 1-3
    failures.imu(core, t, accel, gyro)  .mag(...)  .baro(...)  .gps(...)  .mocap(...)
    rotor_cmd, joint_tau = failures.outputs(t, rotor_cmd, joint_tau)

PX4 refuses the command with MAV_RESULT_DENIED while SYS_FAILURE_EN is 0 (mavlink_receiver), and
its simulator module (SimulatorMavlink::check_failure_injections) and control allocator
(FailureInjector) apply what they support to the samples they publish and the outputs they send:
`instance` 0 means every instance, 1..N one of them (1-based), the ACK is ACCEPTED for a supported
unit and type and UNSUPPORTED otherwise. Here the same happens between the simulator link and the
flight core: a failed sensor's samples are changed or withheld before the estimator sees them, a
failed motor's or servo's command is changed before it goes to the plant. The plant itself is
untouched, so the failure is the autopilot's own view, exactly as in PX4 SITL.

Units and types (PX4 supports a subset; the rest is this vehicle's decision, each pinned by a test):

| unit (instances) | types |
|---|---|
| gyro, accel, mag, baro, gps, vio = motion capture (1) | off, stuck, garbage, wrong, slow, delayed, intermittent |
| motor (4, PX4 order) | off (PX4's stuck and wrong act on ESC telemetry, which this vehicle has none of) |
| servo = the arm's joints (2) | off, stuck, garbage, wrong, slow, delayed, intermittent |

- off: a sensor sends nothing; a motor stops (command 0); a servo goes limp (torque 0).
- stuck: the first sample after the injection is repeated at the sensor's rate (PX4 repeats the
  last one before it: one sample period apart); a servo keeps the torque it had.
- garbage: uniform random values over the sensor's full range (`GARBAGE_RANGE`); random servo
  torque within AM_TAU_MAX_NM.
- wrong: plausible but wrong values (`WRONG_OFFSET`: a bias, an offset position, a rotated field);
  a servo's torque with the wrong sign.
- slow: a sensor at a tenth of its rate; a servo that follows its command with a 0.3 s lag.
- delayed: samples 0.3 s late; servo commands 0.1 s late.
- intermittent: on and off in turns of 0.2-1.0 s (seeded): samples are lost, a servo goes limp.
The flight core takes accel and gyro together, so a failed accel or gyro withholds both.
`ok` clears a failure. Refusals carry a reason (the ground link sends it as a STATUSTEXT).
"""

from __future__ import annotations

import math
import random
from collections import deque

from mavlink_dialect import mavlink as M

from autopilot.commander import ACCEPTED, Result

SENSORS = ("gyro", "accel", "mag", "baro", "gps", "mocap")
UNITS = {M.FAILURE_UNIT_SENSOR_GYRO: "gyro", M.FAILURE_UNIT_SENSOR_ACCEL: "accel", M.FAILURE_UNIT_SENSOR_MAG: "mag",
         M.FAILURE_UNIT_SENSOR_BARO: "baro", M.FAILURE_UNIT_SENSOR_GPS: "gps", M.FAILURE_UNIT_SENSOR_VIO: "mocap",
         M.FAILURE_UNIT_SYSTEM_MOTOR: "motor", M.FAILURE_UNIT_SYSTEM_SERVO: "servo"}
ABSENT = {M.FAILURE_UNIT_SENSOR_OPTICAL_FLOW: "optical flow sensor", M.FAILURE_UNIT_SENSOR_DISTANCE_SENSOR:
          "distance sensor", M.FAILURE_UNIT_SENSOR_AIRSPEED: "airspeed sensor", M.FAILURE_UNIT_SYSTEM_BATTERY:
          "battery monitor", M.FAILURE_UNIT_SYSTEM_AVOIDANCE: "avoidance system",
          M.FAILURE_UNIT_SYSTEM_RC_SIGNAL: "RC receiver", M.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL: "injectable MAVLink link"}
TYPES = {M.FAILURE_TYPE_OK: "ok", M.FAILURE_TYPE_OFF: "off", M.FAILURE_TYPE_STUCK: "stuck",
         M.FAILURE_TYPE_GARBAGE: "garbage", M.FAILURE_TYPE_WRONG: "wrong", M.FAILURE_TYPE_SLOW: "slow",
         M.FAILURE_TYPE_DELAYED: "delayed", M.FAILURE_TYPE_INTERMITTENT: "intermittent"}
ALL_TYPES = frozenset(("off", "stuck", "garbage", "wrong", "slow", "delayed", "intermittent"))
SUPPORTED = {**{u: ALL_TYPES for u in SENSORS}, "motor": frozenset(("off",)), "servo": ALL_TYPES}
INSTANCES = {**{u: 1 for u in SENSORS}, "motor": 4, "servo": 2}

SLOW_DIVIDER = 10
DELAY_US = {"sensor": 300_000, "servo": 100_000}
SERVO_LAG_S = 0.3
INTERMITTENT_S = (0.2, 1.0)
# Full-scale ranges (PX4 driver defaults: 2000 deg/s, 16 g, 4 gauss, 300-1100 hPa), per value.
GARBAGE_RANGE = {
    "gyro": [(-34.9, 34.9)] * 3, "accel": [(-156.9, 156.9)] * 3, "mag": [(-4.0, 4.0)] * 3,
    "baro": [(300.0, 1100.0), (-40.0, 85.0)],
    "gps": [(-90.0, 90.0), (-180.0, 180.0), (-500.0, 9000.0), (-50.0, 50.0), (-50.0, 50.0), (-50.0, 50.0)],
    "mocap": [(-100.0, 100.0)] * 3 + [(-1.0, 1.0)] * 4,
}
# Wrong but plausible: gyro +0.1 rad/s roll bias, accel +2 m/s^2 forward, the field turned 30 deg
# about down (a heading error), +1.2 hPa (about 10 m lower), GPS 20 m north, mocap 0.5 m north.
WRONG_OFFSET = {
    "gyro": (0.1, 0.0, 0.0), "accel": (2.0, 0.0, 0.0), "baro": (1.2, 0.0),
    "gps": (20.0 / 111_195.0, 0.0, 0.0, 0.0, 0.0, 0.0), "mocap": (0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
}
MAG_WRONG_YAW_RAD = math.radians(30.0)


class Fault:
    """One failure of one stream: takes each sample (a flat tuple) and returns what to pass on,
    or None to withhold it."""

    def __init__(self, unit: str, kind: str, now_us: int, rng: random.Random, tau_max_nm: float = 1.0):
        self.unit, self.kind, self.rng = unit, kind, rng
        self.is_servo = unit == "servo"
        self.held: tuple | None = None
        self.count = 0
        self.queue: deque = deque()
        self.delay_us = DELAY_US["servo" if self.is_servo else "sensor"]
        self.tau_max = tau_max_nm
        self.lagged: float | None = None
        self.last_us = now_us
        self.on = True
        self.toggle_us = now_us + self._period_us()

    def _period_us(self) -> int:
        return int(self.rng.uniform(*INTERMITTENT_S) * 1e6)

    def apply(self, t_us: int, v: tuple) -> tuple | None:
        k = self.kind
        if k == "off":
            return (0.0,) * len(v) if self.is_servo else None
        if k == "stuck":
            if self.held is None:
                self.held = v
            return self.held
        if k == "garbage":
            if self.is_servo:
                return tuple(self.rng.uniform(-self.tau_max, self.tau_max) for _ in v)
            return tuple(self.rng.uniform(lo, hi) for lo, hi in GARBAGE_RANGE[self.unit][:len(v)])
        if k == "wrong":
            if self.is_servo:
                return tuple(-x for x in v)
            if self.unit == "mag":
                c, s = math.cos(MAG_WRONG_YAW_RAD), math.sin(MAG_WRONG_YAW_RAD)
                return (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])
            return tuple(x + d for x, d in zip(v, WRONG_OFFSET[self.unit]))
        if k == "slow":
            if self.is_servo:
                dt = max(0.0, (t_us - self.last_us) * 1e-6)
                self.last_us = t_us
                a = 1.0 - math.exp(-dt / SERVO_LAG_S)
                self.lagged = v[0] if self.lagged is None else self.lagged + a * (v[0] - self.lagged)
                return (self.lagged,)
            self.count += 1
            return v if self.count % SLOW_DIVIDER == 1 else None
        if k == "delayed":
            if self.held is None:
                self.held = v  # a servo holds its command until the delayed ones arrive
            self.queue.append((t_us, v))
            out = None
            while self.queue and self.queue[0][0] <= t_us - self.delay_us:
                out = self.queue.popleft()[1]
            if self.is_servo:
                return out if out is not None else self.held
            return out
        # intermittent
        while t_us >= self.toggle_us:
            self.on = not self.on
            self.toggle_us += self._period_us()
        if self.on:
            return v
        return (0.0,) * len(v) if self.is_servo else None


class FailureInjector:
    def __init__(self, params, seed: int = 0):
        self.params = params
        self.rng = random.Random(seed)
        self.faults: dict[tuple[str, int], Fault] = {}  # (unit, instance 1..N) -> fault
        self.sensor_faults = False  # fast path: nothing to do on the sample path
        self.sent: tuple[int, tuple, tuple] | None = None  # (time, rotor_cmd, joint_tau) sent to the plant

    # -- the command ---------------------------------------------------------------------------
    def inject(self, unit_f: float, type_f: float, instance_f: float, now_us: int) -> Result:
        if not all(math.isfinite(x) for x in (unit_f, type_f)):
            return Result(M.MAV_RESULT_DENIED, "inject failure: unit and type must be finite")
        if not int(self.params["SYS_FAILURE_EN"]):
            return Result(M.MAV_RESULT_DENIED, "Failure injection disabled: set SYS_FAILURE_EN to 1")
        code, tcode = int(round(unit_f)), int(round(type_f))
        instance = int(round(instance_f)) if math.isfinite(instance_f) else 0
        unit = UNITS.get(code)
        if unit is None:
            what = ABSENT.get(code)
            return Result(M.MAV_RESULT_UNSUPPORTED,
                          f"inject failure: this vehicle has no {what}" if what else f"inject failure: unit {code} unknown")
        kind = TYPES.get(tcode)
        if kind is None or (kind != "ok" and kind not in SUPPORTED[unit]):
            why = " (ESC telemetry, which this vehicle has none of)" if unit == "motor" and kind in ("stuck", "wrong") else ""
            return Result(M.MAV_RESULT_UNSUPPORTED, f"inject failure: {unit} {kind or tcode} not supported{why}")
        n = INSTANCES[unit]
        if not 0 <= instance <= n:
            return Result(M.MAV_RESULT_DENIED, f"inject failure: {unit} instance {instance}: this vehicle has "
                                               f"{n} (1..{n}, 0 = all)")
        tau_max = self.params["AM_TAU_MAX_NM"]
        for i in range(1, n + 1) if instance == 0 else (instance,):
            if kind == "ok":
                self.faults.pop((unit, i), None)
            else:
                self.faults[(unit, i)] = Fault(unit, kind, now_us, self.rng, tau_max)
        self.sensor_faults = any(u in SENSORS for u, _ in self.faults)
        which = "all" if instance == 0 and n > 1 else str(instance or 1)
        return Result(M.MAV_RESULT_ACCEPTED, f"Failure injected: {unit} {which if n > 1 else ''} {kind}".replace("  ", " "))

    def active(self) -> dict[str, str]:
        """{"gps": "off", "motor 2": "off", ...}: what is failed now."""
        return {(u if INSTANCES[u] == 1 else f"{u} {i}"): f.kind for (u, i), f in sorted(self.faults.items())}

    def failed(self, unit: str, instance: int = 1) -> str | None:
        f = self.faults.get((unit, instance))
        return f.kind if f is not None else None

    # -- the sample path (simulator link -> flight core) -----------------------------------------
    def _pass(self, unit: str, t_us: int, v: tuple) -> tuple | None:
        f = self.faults.get((unit, 1))
        return v if f is None else f.apply(t_us, v)

    def imu(self, core, t_us: int, accel, gyro) -> None:
        if self.sensor_faults:
            accel, gyro = self._pass("accel", t_us, tuple(accel)), self._pass("gyro", t_us, tuple(gyro))
            if accel is None or gyro is None:
                return
        core.on_imu(t_us, accel, gyro)

    def mag(self, core, t_us: int, mag) -> None:
        if self.sensor_faults:
            mag = self._pass("mag", t_us, tuple(mag))
            if mag is None:
                return
        core.on_mag(t_us, mag)

    def baro(self, core, t_us: int, pressure_hpa: float, temperature_degc: float = math.nan) -> None:
        if self.sensor_faults:
            v = self._pass("baro", t_us, (pressure_hpa, temperature_degc))
            if v is None:
                return
            pressure_hpa, temperature_degc = v
        core.on_baro(t_us, pressure_hpa, temperature_degc)

    def gps(self, t_us: int, lat_deg: float, lon_deg: float, alt_m: float, vel_ned_m_s):
        """The fix to use, or None (the caller feeds the core and the vehicle's GPS status)."""
        v = (lat_deg, lon_deg, alt_m, *vel_ned_m_s)
        if self.sensor_faults:
            v = self._pass("gps", t_us, v)
        return v

    def mocap(self, core, t_us: int, pos_ned_m, q_wxyz) -> None:
        if self.sensor_faults:
            v = self._pass("mocap", t_us, (*pos_ned_m, *q_wxyz))
            if v is None:
                return
            pos_ned_m, q_wxyz = v[:3], v[3:]
        core.on_mocap(t_us, pos_ned_m, q_wxyz)

    # -- the output path (flight core -> simulator link) -------------------------------------------
    def outputs(self, t_us: int, rotor_cmd, joint_tau_nm) -> tuple[tuple, tuple]:
        if self.faults:
            rotor_cmd = tuple(0.0 if ("motor", i + 1) in self.faults else u for i, u in enumerate(rotor_cmd))
            tau = []
            for i, x in enumerate(joint_tau_nm):
                f = self.faults.get(("servo", i + 1))
                tau.append(x if f is None else f.apply(t_us, (x,))[0])
            joint_tau_nm = tuple(tau)
        self.sent = (t_us, rotor_cmd, joint_tau_nm)
        return rotor_cmd, joint_tau_nm
