"""What the plant records of a flight: ground truth at the logged samples (NED/FRD).

One row per logged sample; `sim.record.merge` joins these rows with the autopilot's on the
sample time and derives the figure columns. The in-process runner and the plant process write
the same rows, so the two paths compare file for file.
"""

from __future__ import annotations

PLANT_COLUMNS = (
    "time_us",
    "quad_n_m", "quad_e_m", "quad_d_m", "quad_qw", "quad_qx", "quad_qy", "quad_qz",
    "ee_n_m", "ee_e_m", "ee_d_m", "ee_qw", "ee_qx", "ee_qy", "ee_qz",
    "q1_rad", "q2_rad",
)


def plant_row(time_us: int, truth) -> list[float]:
    return [float(time_us), *truth.pos_ned_m, *truth.q_wxyz, *truth.ee_pos_ned_m, *truth.ee_q_wxyz, *truth.q_rad]
