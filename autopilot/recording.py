"""What the autopilot records of a flight: targets, references, setpoints and outputs.

One row per logged sample, from the bus after `FlightCore.step`; `sim.record.merge` joins these
rows with the plant's on the sample time.
"""

from __future__ import annotations

import math

from autopilot.topics import ActuatorOutputs, Bus

AUTOPILOT_COLUMNS = (
    "time_us",
    "ee_target_n_m", "ee_target_e_m", "ee_target_d_m", "ee_target_yaw_rad", "ee_target_pitch_rad",
    "quad_ref_n_m", "quad_ref_e_m", "quad_ref_d_m",
    "quad_roll_sp_rad", "quad_pitch_sp_rad", "quad_yaw_ref_rad",
    "q1_ref_rad", "q2_ref_rad", "tau1_nm", "tau2_nm",
    "rotor0_cmd", "rotor1_cmd", "rotor2_cmd", "rotor3_cmd",
    "est_n_m", "est_e_m", "est_d_m", "saturated",
)

_NAN3 = (math.nan, math.nan, math.nan)


def autopilot_row(time_us: int, bus: Bus, out: ActuatorOutputs) -> list[float]:
    t = bus.ee_target
    target = [*t.pos_ned_m, t.yaw_rad, t.pitch_rad] if t is not None else [math.nan] * 5
    ref = bus.reference
    sp = bus.attitude_sp
    st = bus.state
    return [
        float(time_us), *target,
        *(ref.pos_ned_m if ref is not None else _NAN3),
        *((sp.roll_rad, sp.pitch_rad, sp.yaw_rad) if sp is not None else _NAN3),
        *(ref.q_rad if ref is not None else (math.nan, math.nan)),
        *out.joint_tau_nm, *out.rotor_cmd,
        *(st.pos_ned_m if st is not None else _NAN3),
        1.0 if out.saturated else 0.0,
    ]
