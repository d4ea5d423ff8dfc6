"""The in-process runner: plant and flight core in one loop, no sockets (PX4's SIH).

The cycle is the lockstep cycle of the MAVLink path: sample -> core.step -> apply -> advance,
one sensor step (2 ms) at a time, so both paths give the same trajectory for the same seed.
"""

from __future__ import annotations

import struct
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from autopilot.core import FlightCore
from autopilot.params import ParamStore
from autopilot.recording import AUTOPILOT_COLUMNS, autopilot_row
from autopilot.ulog import FlightLogger
from autopilot.topics import EeTarget
from sitl.faults import FaultTimeline
from sitl.frames import vec_world_to_ned
from sim.record import merge
from sitl.plant import Plant
from sitl.recording import PLANT_COLUMNS, plant_row
from sitl.sensors import SensorConfig

# The paper's task in its own frame (x north, y west, z up), converted once to NED.
PAPER_EE_TARGET_WORLD_M = (0.77587, 0.5, 1.3816)
PAPER_EE_TARGET_NED_M = vec_world_to_ned(PAPER_EE_TARGET_WORLD_M)

def f32(values) -> tuple[float, ...]:
    """Values as the MAVLink link carries them (float32), so the in-process path and the two
    processes see the same numbers and fly the same trajectory for the same seed. Integer wire
    fields (GPS degE7, mm, cm/s) are rounded where they are fed."""
    n = len(values)
    return _F32[n].unpack(_F32[n].pack(*values))


_F32 = {n: struct.Struct(f"<{n}f") for n in range(1, 5)}
_F32_4, _F32_6, _F32_TRUTH = struct.Struct("<4f"), struct.Struct("<6f"), struct.Struct("<20f")


@dataclass
class TargetEvent:
    time_s: float
    target: EeTarget


@dataclass
class RunConfig:
    gains: str = "paper"
    inertia: str = "paper"
    state: str = "truth"
    duration_s: float = 120.0
    seed: int = 0
    noise: bool = True
    log_hz: float = 100.0
    targets: list[TargetEvent] = field(default_factory=lambda: [TargetEvent(0.0, EeTarget(PAPER_EE_TARGET_NED_M))])
    param_overrides: dict[str, float] = field(default_factory=dict)
    payload_kg: float = 0.0
    wind_force_ned_n: tuple[float, float, float] = (0.0, 0.0, 0.0)
    keyframe: str = "hover"
    sensors: SensorConfig | None = None  # None: the defaults (noise on unless `noise` is False)
    gps: bool = True
    mocap: bool = True
    ulog_dir: Path | None = None  # write the onboard ULog of the flight here
    faults: tuple = ()  # sitl.faults.Fault timeline (a scenario's [[faults]])


@dataclass
class RunResult:
    record: dict[str, np.ndarray]
    sim_time_s: float
    wall_time_s: float
    rotor_saturation_frac: float
    rotor_saturation_after_1s_frac: float
    ticks: int
    cpu_time_s: float | None = None  # the flight loop's CPU time (this process): robust to a shared machine


def run(cfg: RunConfig, progress: Callable[[float], None] | None = None,
        on_sample: Callable[[Plant, int, object], None] | None = None) -> RunResult:
    """Fly `cfg`. `progress(t_s)` is called about 100 times; `on_sample(plant, t_us, ee_target)`
    after every sample (a video recorder, say)."""
    params = ParamStore(cfg.gains, cfg.param_overrides)
    sensors = replace(cfg.sensors or SensorConfig(), gps_enabled=cfg.gps, mocap_enabled=cfg.mocap)
    if not cfg.noise:
        sensors = sensors.without_noise()
    plant = Plant(cfg.inertia, seed=cfg.seed, sensors=sensors)
    if cfg.payload_kg:
        plant.set_payload_mass(cfg.payload_kg)
    plant.reset(cfg.keyframe)
    if any(cfg.wind_force_ned_n):
        plant.set_wind_force(cfg.wind_force_ned_n)
    faults = FaultTimeline(cfg.faults)
    has_faults = bool(faults)
    core = FlightCore(params, cfg.state)
    core.arm()
    tau_max, servo_max = params["AM_TAU_MAX_NM"], plant.servo_torque_max_nm
    flight_log = FlightLogger(cfg.ulog_dir, core, params) if cfg.ulog_dir is not None else None
    events = sorted(cfg.targets, key=lambda e: e.time_s)
    n_events = len(events)
    step_us = plant.step_us
    n_ticks = int(round(cfg.duration_s * 1e6 / step_us))
    log_every = max(1, int(round(1e6 / cfg.log_hz / step_us)))
    plant_rows: list[list[float]] = []  # lists while flying (an append is cheaper than a numpy row store)
    ap_rows: list[list[float]] = []
    sat_ticks = sat_late = 0
    late_from = int(1e6 / step_us)
    next_event = 0
    bus = core.bus
    progress_every = max(1, n_ticks // 100)
    t_wall, t_cpu = time.perf_counter(), time.process_time()
    truth_only = cfg.state == "truth"  # the core reads no sensor: the plant skips its sensor models
    # the per-step calls bound once: this loop is the hot path (about 1.7 % of its instructions)
    sample_state, on_joints, on_truth, step, apply, advance = (plant.sample_state, core.on_joints, core.on_truth,
                                                               core.step, plant.apply, plant.advance)
    pack20, unpack20, pack6, unpack6 = _F32_TRUTH.pack, _F32_TRUTH.unpack, _F32_6.pack, _F32_6.unpack
    for k in range(n_ticks + 1):
        t_us = k * step_us
        log_now = k % log_every == 0
        while next_event < n_events and events[next_event].time_s * 1e6 <= t_us:
            core.set_ee_target(events[next_event].target)
            next_event += 1
        if has_faults:
            faults.before_sample(plant, t_us)
        if truth_only:
            x = sample_state()  # sitl.plant.STATE_FIELDS
            v = unpack20(pack20(*x))
            on_joints(t_us, v[0:2], v[2:4])
            on_truth(t_us, v[4:7], v[7:10], v[10:13], v[13:17], v[17:20])
            if log_now:
                tr = plant.truth(x)  # the rest of the state just sampled, for the record
        else:
            s = plant.sample()
            if has_faults:
                s = faults.sample(s)
            tr = s.truth
            imu = _F32_6.unpack(_F32_6.pack(*s.imu.accel_frd_m_s2, *s.imu.gyro_frd_rad_s))
            core.on_imu(t_us, imu[0:3], imu[3:6])
            if s.mag is not None:
                core.on_mag(t_us, f32(s.mag.mag_frd_gauss))
            if s.baro is not None:
                core.on_baro(t_us, f32((s.baro.pressure_hpa,))[0])
            if s.gps is not None:
                g = s.gps
                core.on_gps(t_us, round(g.lat_deg * 1e7) * 1e-7, round(g.lon_deg * 1e7) * 1e-7,
                            round(g.alt_msl_m * 1000) * 1e-3, tuple(round(x * 100) * 0.01 for x in g.vel_ned_m_s))
            if s.mocap is not None:
                core.on_mocap(t_us, f32(s.mocap.pos_ned_m), f32(s.mocap.q_wxyz))
            if s.joints is not None:
                j = _F32_4.unpack(_F32_4.pack(*s.joints.q_rad, *s.joints.qdot_rad_s))
                core.on_joints(t_us, j[0:2], j[2:4])
        out = step(t_us)
        if flight_log is not None:
            flight_log.after_step(t_us, out)
        if on_sample is not None:
            tgt = bus.ee_target
            on_sample(plant, t_us, tgt.pos_ned_m if tgt is not None else None)
        if out.saturated:
            sat_ticks += 1
            if k >= late_from:
                sat_late += 1
        if log_now:
            plant_rows.append(plant_row(t_us, tr))
            ap_rows.append(autopilot_row(t_us, bus, out))
            if progress is not None and k % progress_every == 0:
                progress(t_us * 1e-6)
        if k == n_ticks:
            break
        rc, jt = out.rotor_cmd, out.joint_tau_nm
        u = unpack6(pack6(*rc, jt[0] / tau_max, jt[1] / tau_max))  # (rotor_cmd: 4 values)
        if has_faults:
            apply(*faults.actuators(t_us, u[0:4], (u[4] * servo_max, u[5] * servo_max)))
        else:
            apply(u, (u[4] * servo_max, u[5] * servo_max))  # (apply reads the first four rotors)
        advance()
    wall, cpu = time.perf_counter() - t_wall, time.process_time() - t_cpu
    if flight_log is not None:
        flight_log.close()
    record = merge(np.array(plant_rows, dtype=float).reshape(-1, len(PLANT_COLUMNS)),
                   np.array(ap_rows, dtype=float).reshape(-1, len(AUTOPILOT_COLUMNS)))
    return RunResult(record, n_ticks * step_us * 1e-6, wall, sat_ticks / (n_ticks + 1),
                     sat_late / max(1, n_ticks + 1 - late_from), n_ticks + 1, cpu)
