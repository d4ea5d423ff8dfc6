"""Attitude loop: roll/pitch PD, eq. (15), and yaw PID, eq. (16), in the series form printed.

    U_rp  = Kp [e_rp - Kd Theta_dot_rp]                      e_rp = Theta*_rp - Theta_rp
    U_yaw = Kp [e_yaw + Ki int(e_yaw) - Kd Omega_z]          e_yaw = psi* - psi, wrapped to [-pi, pi]

Decisions the paper leaves open (each pinned by a test in tests/autopilot/control):
- Theta_dot_rp is the body rate (p, q): it equals the Euler rates at hover and needs no
  differentiation. Omega_z is the body yaw rate r (the printed D gain only makes sense on a rate:
  it gives the yaw loop its damping ratio of about 0.005 on the paper's Izz).
- Roll and pitch torques are tau_x = U_roll, tau_y = U_pitch in FRD; these laws are the same in the
  paper's z-up axes because roll and tau_x, and pitch and tau_y, flip sign together.
- Yaw torque is tau_z = -U_yaw: with the printed Kp = -3 this is the only reading that is
  stabilising (Kp < 0 with tau_z = +U_yaw diverges).
- The yaw integrator is clamped (ATT_Y_I_LIM), a limit the paper does not need but a vehicle does.
- A non-finite yaw input gives zero yaw torque and leaves the integrator unchanged.
"""

from __future__ import annotations

import math


def wrap_pi(a: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def roll_pitch_pd(err_roll_rad: float, err_pitch_rad: float, p_rad_s: float, q_rad_s: float,
                  kp: float, kd: float) -> tuple[float, float]:
    """Eq. (15): (tau_x, tau_y) in N m, body FRD."""
    return kp * (err_roll_rad - kd * p_rad_s), kp * (err_pitch_rad - kd * q_rad_s)


def rate_setpoint(err_rad: float, kd_s: float) -> float:
    """The body rate a series PD drives towards: U = Kp (e - Kd w) = Kp Kd (e / Kd - w), a
    proportional rate loop on w_sp = e / Kd (PX4's vehicle_rates_setpoint); 0 without a D gain."""
    return err_rad / kd_s if kd_s > 0.0 else 0.0


class YawPid:
    """Eq. (16) with its integrator state; `update` returns tau_z (N m, FRD) = -U_yaw."""

    __slots__ = ("kp", "ki", "kd", "i_lim", "integral")

    def __init__(self, kp: float, ki: float, kd: float, i_lim: float):
        self.kp, self.ki, self.kd, self.i_lim = kp, ki, kd, i_lim
        self.integral = 0.0

    def reset(self) -> None:
        self.integral = 0.0

    def update(self, yaw_sp_rad: float, yaw_rad: float, r_rad_s: float, dt_s: float) -> float:
        if not (math.isfinite(yaw_sp_rad) and math.isfinite(yaw_rad) and math.isfinite(r_rad_s) and math.isfinite(dt_s)):
            return 0.0  # no yaw torque, and the integrator keeps its last good value
        e = wrap_pi(yaw_sp_rad - yaw_rad)
        i = self.integral + e * dt_s
        lim = self.i_lim
        self.integral = lim if i > lim else (-lim if i < -lim else i)
        return -self.kp * (e + self.ki * self.integral - self.kd * r_rad_s)
