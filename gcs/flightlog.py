"""A flight record (the columns `gcs.plots.write_paper_figures` draws) from any flight's log.

Sources (`load_record`):
- a telemetry log (.tlog): built from the vehicle's END_EFFECTOR_STATE, ARM_JOINT_STATE,
  LOCAL_POSITION_NED and ATTITUDE (`record_from_tlog`);
- an onboard log (.ulg, the autopilot's ULog): built from its topics (`record_from_ulog`);
- an `amv-sim` / `amv-sitl --out` folder: its ``timeseries.csv``;
- such a CSV file itself.

The tlog record has one row per END_EFFECTOR_STATE (or, without the dialect, per ARM_JOINT_STATE,
LOCAL_POSITION_NED or ATTITUDE, the first present), at the vehicle's time (``time_usec``; ``time_s``
counts from the first row). The other messages are sampled at each row by their own timestamps: the
dialect's messages share ``time_usec``; LOCAL_POSITION_NED and ATTITUDE carry ``time_boot_ms``, whose
offset to ``time_usec`` is estimated from messages that arrived together (the median of their
differences). A value holds until the next message of its type; before the first one it is NaN.

Columns (those of `sim.record.RECORD_COLUMNS` the telemetry carries; missing sources leave their
columns out and `write_paper_figures` skips those figures):
    END_EFFECTOR_STATE  ee_{n,e,d}_m, ee_{roll,pitch,yaw}_rad (ZYX of q), ee_target_{n,e,d}_m,
                        ee_target_{yaw,pitch}_rad, ee_target_roll_rad (the actual roll while there is a
                        target, as sim.record does: the arm cannot control it), ee_pos_err_m
                        (position_error), ee_att_err_rad (attitude_error), ee_status (extra)
    ARM_JOINT_STATE     q1_rad, q2_rad (position), tau1_nm, tau2_nm (effort)
    LOCAL_POSITION_NED  quad_{n,e,d}_m
    ATTITUDE            quad_{roll,pitch,yaw}_rad
Not in the telemetry, so not in the record: the CLIK references (quad_ref_*, q*_ref_rad), attitude
setpoints and rotor commands.
"""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import numpy as np

from autopilot.kinematics import quat_to_euler_zyx
from gcs.plots import load_timeseries_csv
from gcs.session import is_autopilot_heartbeat
from gcs.state import FINAL_WINDOW_S
from gcs.tlog import TlogError, read_tlog

GRID_TYPES = ("END_EFFECTOR_STATE", "ARM_JOINT_STATE", "LOCAL_POSITION_NED", "ATTITUDE")
TIMESERIES_CSV = "timeseries.csv"


class LogError(ValueError):
    """A log that cannot be turned into a record: one line."""


def _columns(t: str, m) -> dict[str, float]:
    if t == "END_EFFECTOR_STATE":
        yaw, pitch, roll = quat_to_euler_zyx(tuple(float(v) for v in m.q))
        has_target = all(math.isfinite(v) for v in m.target)
        return {
            "ee_n_m": m.position[0], "ee_e_m": m.position[1], "ee_d_m": m.position[2],
            "ee_target_n_m": m.target[0], "ee_target_e_m": m.target[1], "ee_target_d_m": m.target[2],
            "ee_roll_rad": roll, "ee_pitch_rad": pitch, "ee_yaw_rad": yaw,
            "ee_target_roll_rad": roll if has_target else math.nan,
            "ee_target_pitch_rad": m.target_pitch, "ee_target_yaw_rad": m.target_yaw,
            "ee_pos_err_m": m.position_error, "ee_att_err_rad": m.attitude_error, "ee_status": float(m.status),
        }
    if t == "ARM_JOINT_STATE":
        n = m.joint_count
        def at(arr, i):
            return float(arr[i]) if i < n else math.nan
        return {"q1_rad": at(m.position, 0), "q2_rad": at(m.position, 1),
                "tau1_nm": at(m.effort, 0), "tau2_nm": at(m.effort, 1)}
    if t == "LOCAL_POSITION_NED":
        return {"quad_n_m": m.x, "quad_e_m": m.y, "quad_d_m": m.z}
    if t == "ATTITUDE":
        return {"quad_roll_rad": m.roll, "quad_pitch_rad": m.pitch, "quad_yaw_rad": m.yaw}
    return {}


def _vehicle_time_us(t: str, m) -> float:
    return float(m.time_usec) if t in ("END_EFFECTOR_STATE", "ARM_JOINT_STATE") else float(m.time_boot_ms) * 1000.0


def _clock(t: str) -> str:
    return "usec" if t in ("END_EFFECTOR_STATE", "ARM_JOINT_STATE") else "boot"


class _Series:
    def __init__(self) -> None:
        self.vt: list[float] = []  # vehicle time, own clock, us
        self.arrival: list[int] = []  # tlog time, us
        self.rows: list[dict[str, float]] = []


def pick_vehicle(path: str | Path, records=None) -> int:
    """The sysid with the most autopilot HEARTBEATs in the log."""
    hb = Counter(r.msg.get_srcSystem() for r in (records if records is not None else read_tlog(path))
                 if not r.sent and is_autopilot_heartbeat(r.msg))
    if not hb:
        raise LogError(f"{path}: no vehicle HEARTBEAT in the log")
    return hb.most_common(1)[0][0]


def record_from_tlog(path: str | Path, sysid: int | None = None) -> dict[str, np.ndarray]:
    try:
        records = [r for r in read_tlog(path) if not r.sent]
    except TlogError as e:
        raise LogError(str(e)) from None
    if sysid is None:
        sysid = pick_vehicle(path, records)
    series: dict[str, _Series] = {t: _Series() for t in GRID_TYPES}
    for r in records:
        m = r.msg
        if m.get_srcSystem() != sysid:
            continue
        t = m.get_type()
        s = series.get(t)
        if s is None:
            continue
        s.vt.append(_vehicle_time_us(t, m))
        s.arrival.append(r.time_us)
        s.rows.append(_columns(t, m))
    grid_type = next((t for t in GRID_TYPES if series[t].rows), None)
    if grid_type is None:
        if not any(r.msg.get_srcSystem() == sysid for r in records):
            raise LogError(f"{path}: no messages from vehicle {sysid}")
        raise LogError(f"{path}: no {', '.join(GRID_TYPES[:-1])} or {GRID_TYPES[-1]} messages from vehicle "
                       f"{sysid}: nothing to plot")
    grid = series[grid_type]
    grid_vt = np.asarray(grid.vt)
    grid_arrival = np.asarray(grid.arrival, dtype=float)
    rec: dict[str, np.ndarray] = {"time_s": (grid_vt - grid_vt[0]) * 1e-6}
    for t in GRID_TYPES:
        s = series[t]
        if not s.rows:
            continue
        names = list(s.rows[0])
        values = np.array([[row[k] for k in names] for row in s.rows], dtype=float)
        if t == grid_type:
            for k, name in enumerate(names):
                rec[name] = values[:, k]
            continue
        vt = np.asarray(s.vt)
        if _clock(t) != _clock(grid_type):
            vt = vt + _clock_offset(grid_arrival, grid_vt, np.asarray(s.arrival, dtype=float), vt)
        idx = _hold_index(vt, grid_vt)
        for k, name in enumerate(names):
            col = np.full(grid_vt.size, np.nan)
            ok = idx >= 0
            col[ok] = values[idx[ok], k]
            rec[name] = col
    return rec


def _hold_index(sample_t: np.ndarray, at: np.ndarray, tol_us: float = 1000.0) -> np.ndarray:
    """For each time in ``at``: the index of the last sample at or before it (-1 if none). ``tol_us``
    absorbs the millisecond truncation of time_boot_ms."""
    order = np.argsort(sample_t, kind="stable")
    idx = np.searchsorted(sample_t[order], at + tol_us, side="right") - 1
    return np.where(idx >= 0, order[np.clip(idx, 0, None)], -1)


def _clock_offset(ref_arrival, ref_vt, arrival, vt) -> float:
    """Offset to add to ``vt`` to put it on the clock of ``ref_vt``: the median, over the messages,
    of (reference time of the reference message that arrived closest) - (own time)."""
    j = np.clip(np.searchsorted(ref_arrival, arrival), 1, max(1, ref_arrival.size - 1))
    if ref_arrival.size > 1:
        prev_closer = np.abs(arrival - ref_arrival[j - 1]) < np.abs(arrival - ref_arrival[j])
        j = np.where(prev_closer, j - 1, j)
    else:
        j = np.zeros_like(j)
    return float(np.median(ref_vt[j] - vt))


def is_amv_sim_folder(path: Path) -> bool:
    return path.is_dir() and (path / TIMESERIES_CSV).is_file()


def load_record(path: str | Path, sysid: int | None = None) -> tuple[dict[str, np.ndarray], str]:
    """(record, description of the source) from a .tlog, an amv-sim folder or its timeseries.csv."""
    path = Path(path)
    if not path.exists():
        raise LogError(f"{path}: no such file or folder")
    if path.is_dir():
        if not is_amv_sim_folder(path):
            raise LogError(f"{path}: a folder without {TIMESERIES_CSV} (not an amv-sim output folder)")
        return _csv(path / TIMESERIES_CSV), f"amv-sim folder {path}"
    if path.suffix.lower() == ".csv":
        return _csv(path), f"time series {path}"
    if path.suffix.lower() == ".ulg":
        return record_from_ulog(path), f"onboard log {path}"
    return record_from_tlog(path, sysid), f"telemetry log {path}"


def record_from_ulog(path: str | Path) -> dict[str, np.ndarray]:
    """The record from an onboard ULog (`autopilot.ulog`). PX4 logs each topic at its own interval,
    so rows are the samples of the fastest position topic (the arm's `end_effector_state`, else
    `vehicle_local_position`) and every other field is linearly interpolated at those instants
    (NaN outside its samples)."""
    try:
        from pyulog import ULog

        log = ULog(str(path))
    except Exception as e:  # pyulog raises plain exceptions for damaged files
        raise LogError(f"{path}: not a readable ULog ({type(e).__name__}: {e})") from None
    topics = {d.name: d.data for d in log.data_list}
    if "vehicle_local_position" not in topics:
        raise LogError(f"{path}: no vehicle_local_position topic (not a flight log of this autopilot)")
    grid = topics.get("end_effector_state", topics["vehicle_local_position"])
    t = grid["timestamp"].astype(np.int64)
    rec: dict[str, np.ndarray] = {"time_s": (t - t[0]) * 1e-6}

    def joined(topic: str, field: str) -> np.ndarray:
        d = topics.get(topic)
        if d is None or field not in d:
            return np.full(len(t), np.nan)
        if d is grid:
            return d[field].astype(float)
        ts = d["timestamp"].astype(np.int64)
        v = d[field].astype(float)
        out = np.interp(t, ts, v)
        out[(t < ts[0]) | (t > ts[-1])] = np.nan
        return out

    for a, f in (("n", "x"), ("e", "y"), ("d", "z")):
        rec[f"quad_{a}_m"] = joined("vehicle_local_position", f)
    q = np.stack([joined("vehicle_attitude", f"q[{i}]") for i in range(4)], axis=1)
    ypr = np.array([quat_to_euler_zyx(x) if np.all(np.isfinite(x)) else (np.nan,) * 3 for x in q]).reshape(-1, 3)
    rec["quad_roll_rad"], rec["quad_pitch_rad"], rec["quad_yaw_rad"] = ypr[:, 2], ypr[:, 1], ypr[:, 0]
    rec["quad_roll_sp_rad"] = joined("vehicle_attitude_setpoint", "roll_body")
    rec["quad_pitch_sp_rad"] = joined("vehicle_attitude_setpoint", "pitch_body")
    rec["quad_yaw_ref_rad"] = joined("vehicle_attitude_setpoint", "yaw_body")
    for i, a in enumerate("ned"):
        rec[f"ee_{a}_m"] = joined("end_effector_state", f"position[{i}]")
        rec[f"ee_target_{a}_m"] = joined("end_effector_state", f"target[{i}]")
    rec["ee_pos_err_m"] = joined("end_effector_state", "position_error")
    for j in (1, 2):
        rec[f"q{j}_rad"] = joined("arm_joint_state", f"position[{j - 1}]")
        rec[f"tau{j}_nm"] = joined("arm_joint_state", f"effort[{j - 1}]")
    for r in range(4):
        rec[f"rotor{r}_cmd"] = joined("actuator_motors", f"control[{r}]")
    return rec


def _csv(path: Path) -> dict[str, np.ndarray]:
    try:
        rec = load_timeseries_csv(path)
    except (OSError, ValueError, StopIteration) as e:
        raise LogError(f"{path}: not a readable time series CSV ({e})") from None
    if "time_s" not in rec:
        raise LogError(f"{path}: no time_s column (not an amv-sim time series)")
    return rec


def final_error(rec: dict[str, np.ndarray], name: str = "ee_pos_err_m",
                window_s: float = FINAL_WINDOW_S) -> tuple[float, float] | None:
    """(last finite value, mean over the last ``window_s`` seconds of the last stretch of finite values)
    of an error column: the end of the last end-effector task (the error is NaN without a target, e.g.
    while landing). None if the column has no finite value."""
    col = rec.get(name)
    if col is None:
        return None
    finite = np.isfinite(col)
    idx = np.flatnonzero(finite)
    if not idx.size:
        return None
    end = idx[-1]
    gaps = np.flatnonzero(~finite[: end + 1])
    start = gaps[-1] + 1 if gaps.size else 0
    t = rec["time_s"][start: end + 1]
    e = col[start: end + 1]
    window = t >= t[-1] - window_s
    return float(col[end]), float(np.mean(e[window]))
