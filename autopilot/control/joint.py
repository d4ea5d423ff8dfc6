"""Joint loop, eq. (19): independent PD per joint, in the series form printed.

    tau = Kp [Kp1 (q_ref - q) - Kd q_dot] + tau_ff,   clamped to the servo limit.

The effective gains are P = Kp Kp1 and D = Kp Kd (paper: 50 N m/rad and 0.1 N m s/rad).
Decision: tau_ff is the joint gravity feed-forward (`kinematics.joint_gravity_torque`, negated) when
JNT_GFF = 1 and zero otherwise. The paper has none; its absence is the 2.5e-3 rad attitude floor
of the paper's result (joint sag under about 0.10 N m).
Stability needs the loop fast enough: with the paper's gains a zero-order hold at 250 Hz is
exactly marginal (D = P T / 2), hence the default 500 Hz (SCH_JNT_HZ).
"""

from __future__ import annotations


def joint_pd(q_ref_rad: float, q_rad: float, qdot_rad_s: float, kp: float, kp1: float, kd: float,
             tau_ff_nm: float, tau_max_nm: float) -> float:
    tau = kp * (kp1 * (q_ref_rad - q_rad) - kd * qdot_rad_s) + tau_ff_nm
    if tau != tau:  # NaN in, nothing out
        return 0.0
    return tau_max_nm if tau > tau_max_nm else (-tau_max_nm if tau < -tau_max_nm else tau)
