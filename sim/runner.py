"""The in-process runner: plant and flight core in one loop, no sockets (PX4's SIH).

The cycle is the lockstep cycle of the MAVLink path: sample -> core.step -> apply -> advance,
one sensor step (2 ms) at a time, so both paths give the same trajectory for the same seed.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from autopilot.core import FlightCore
from autopilot.kinematics import quat_to_euler_zyx
from autopilot.params import ParamStore
from autopilot.topics import EeTarget
from sitl.frames import vec_world_to_ned
from sitl.plant import Plant
from sitl.sensors import SensorConfig

# The paper's task in its own frame (x north, y west, z up), converted once to NED.
PAPER_EE_TARGET_WORLD_M = (0.77587, 0.5, 1.3816)
PAPER_EE_TARGET_NED_M = vec_world_to_ned(PAPER_EE_TARGET_WORLD_M)

COLUMNS = (
    "time_s",
    "ee_n_m", "ee_e_m", "ee_d_m", "ee_target_n_m", "ee_target_e_m", "ee_target_d_m",
    "ee_roll_rad", "ee_pitch_rad", "ee_yaw_rad",
    "ee_target_roll_rad", "ee_target_pitch_rad", "ee_target_yaw_rad",
    "ee_pos_err_m", "ee_att_err_rad",
    "quad_n_m", "quad_e_m", "quad_d_m", "quad_ref_n_m", "quad_ref_e_m", "quad_ref_d_m",
    "quad_roll_rad", "quad_pitch_rad", "quad_yaw_rad",
    "quad_roll_sp_rad", "quad_pitch_sp_rad", "quad_yaw_ref_rad",
    "q1_rad", "q2_rad", "q1_ref_rad", "q2_ref_rad", "tau1_nm", "tau2_nm",
    "rotor0_cmd", "rotor1_cmd", "rotor2_cmd", "rotor3_cmd",
    "est_pos_err_m", "saturated",
)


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


def quat_angle_between(q1, q2) -> float:
    """Geodesic angle between two unit quaternions (rad)."""
    d = abs(q1[0] * q2[0] + q1[1] * q2[1] + q1[2] * q2[2] + q1[3] * q2[3])
    return 2.0 * math.acos(min(1.0, d))


def quat_from_ypr(yaw: float, pitch: float, roll: float) -> tuple[float, float, float, float]:
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def ee_attitude_error_rad(ee_q_wxyz, target: EeTarget) -> float:
    """Attitude error of the EE about the axes it can control: the target's yaw and pitch with
    the actual roll (EE roll is unreachable for this arm, it follows the quadrotor's roll)."""
    _, _, roll = quat_to_euler_zyx(ee_q_wxyz)
    return quat_angle_between(ee_q_wxyz, quat_from_ypr(target.yaw_rad, target.pitch_rad, roll))


@dataclass
class RunResult:
    record: dict[str, np.ndarray]
    sim_time_s: float
    wall_time_s: float
    rotor_saturation_frac: float
    rotor_saturation_after_1s_frac: float
    ticks: int


def run(cfg: RunConfig, progress: Callable[[float], None] | None = None) -> RunResult:
    params = ParamStore(cfg.gains, cfg.param_overrides)
    sensors = cfg.sensors or SensorConfig()
    if not cfg.noise:
        sensors = sensors.without_noise()
    plant = Plant(cfg.inertia, seed=cfg.seed, sensors=sensors)
    if cfg.payload_kg:
        plant.set_payload_mass(cfg.payload_kg)
    plant.reset(cfg.keyframe)
    if any(cfg.wind_force_ned_n):
        plant.set_wind_force(cfg.wind_force_ned_n)
    core = FlightCore(params, cfg.state)
    core.arm()
    events = sorted(cfg.targets, key=lambda e: e.time_s)
    step_us = plant.step_us
    n_ticks = int(round(cfg.duration_s * 1e6 / step_us))
    log_every = max(1, int(round(1e6 / cfg.log_hz / step_us)))
    n_rows = n_ticks // log_every + 1
    rows = np.full((n_rows, len(COLUMNS)), np.nan)
    row = 0
    sat_ticks = sat_late = 0
    late_from = int(1e6 / step_us)
    target = events[0].target if events and events[0].time_s <= 0.0 else None
    next_event = 0
    bus = core.bus
    progress_every = max(1, n_ticks // 100)
    t_wall = time.perf_counter()
    for k in range(n_ticks + 1):
        t_us = k * step_us
        while next_event < len(events) and events[next_event].time_s * 1e6 <= t_us:
            target = events[next_event].target
            core.set_ee_target(target)
            next_event += 1
        s = plant.sample()
        tr = s.truth
        imu = s.imu
        core.on_imu(t_us, imu.accel_frd_m_s2, imu.gyro_frd_rad_s)
        if s.mag is not None:
            core.on_mag(t_us, s.mag.mag_frd_gauss)
        if s.baro is not None:
            core.on_baro(t_us, s.baro.pressure_hpa)
        if s.gps is not None:
            g = s.gps
            core.on_gps(t_us, g.lat_deg, g.lon_deg, g.alt_msl_m, g.vel_ned_m_s)
        if s.mocap is not None:
            core.on_mocap(t_us, s.mocap.pos_ned_m, s.mocap.q_wxyz)
        if cfg.state == "truth":
            core.on_joints(t_us, tr.q_rad, tr.qdot_rad_s)
            core.on_truth(t_us, tr.pos_ned_m, tr.vel_ned_m_s, tr.accel_ned_m_s2, tr.q_wxyz, tr.omega_frd_rad_s)
        elif s.joints is not None:
            core.on_joints(t_us, s.joints.q_rad, s.joints.qdot_rad_s)
        out = core.step(t_us)
        if out.saturated:
            sat_ticks += 1
            if k >= late_from:
                sat_late += 1
        if k % log_every == 0:
            _log_row(rows[row], t_us, tr, bus, target, out)
            row += 1
            if progress is not None and k % progress_every == 0:
                progress(t_us * 1e-6)
        if k == n_ticks:
            break
        plant.apply(out.rotor_cmd, out.joint_tau_nm)
        plant.advance()
    wall = time.perf_counter() - t_wall
    record = {name: rows[:row, i].copy() for i, name in enumerate(COLUMNS)}
    return RunResult(record, n_ticks * step_us * 1e-6, wall, sat_ticks / (n_ticks + 1),
                     sat_late / max(1, n_ticks + 1 - late_from), n_ticks + 1)


def _log_row(r: np.ndarray, t_us: int, tr, bus, target: EeTarget | None, out) -> None:
    yaw, pitch, roll = quat_to_euler_zyx(tr.ee_q_wxyz)
    qy, qp, qr = quat_to_euler_zyx(tr.q_wxyz)
    ep = tr.ee_pos_ned_m
    vals = [t_us * 1e-6, ep[0], ep[1], ep[2]]
    if target is not None:
        tp = target.pos_ned_m
        err = math.sqrt((tp[0] - ep[0]) ** 2 + (tp[1] - ep[1]) ** 2 + (tp[2] - ep[2]) ** 2)
        vals += [tp[0], tp[1], tp[2], roll, pitch, yaw, roll, target.pitch_rad, target.yaw_rad, err,
                 ee_attitude_error_rad(tr.ee_q_wxyz, target)]
    else:
        vals += [math.nan] * 3 + [roll, pitch, yaw] + [math.nan] * 5
    p = tr.pos_ned_m
    vals += [p[0], p[1], p[2]]
    ref = bus.reference
    vals += list(ref.pos_ned_m) if ref is not None else [math.nan] * 3
    vals += [qr, qp, qy]
    sp = bus.attitude_sp
    vals += [sp.roll_rad, sp.pitch_rad, sp.yaw_rad] if sp is not None else [math.nan] * 3
    vals += [tr.q_rad[0], tr.q_rad[1]]
    vals += list(ref.q_rad) if ref is not None else [math.nan] * 2
    vals += [out.joint_tau_nm[0], out.joint_tau_nm[1], *out.rotor_cmd]
    st = bus.state
    if st is not None:
        e = st.pos_ned_m
        vals.append(math.sqrt((e[0] - p[0]) ** 2 + (e[1] - p[1]) ** 2 + (e[2] - p[2]) ** 2))
    else:
        vals.append(math.nan)
    vals.append(1.0 if out.saturated else 0.0)
    r[:] = vals
