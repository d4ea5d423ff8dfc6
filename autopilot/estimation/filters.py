"""Estimation laws: an attitude filter with gyro-bias learning, and a per-axis
Kalman filter for position and velocity driven by the accelerometer.

Attitude: q is integrated from the bias-corrected gyro; an error-state Kalman filter per body
axis (angle error, gyro-bias error) fuses observed errors: from the motion-capture attitude
(e = 2 vec(q^-1 q_mocap)) or, without motion capture, from gravity and the magnetometer.

Position: per NED axis, state [p, v], input a = R (f - b_a) + g; measurements are motion-capture
position, or GPS position and velocity plus barometric height. Each axis is a 2-state filter, so
the whole update is scalar arithmetic (no matrices on the hot path).

Everything here is pure: inputs, time steps and noise levels in, state out.
"""

from __future__ import annotations

import math


def quat_mul(a, b) -> tuple[float, float, float, float]:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def quat_normalize(q) -> tuple[float, float, float, float]:
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if not n > 0.0:
        return (1.0, 0.0, 0.0, 0.0)
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def rotate(q, v) -> tuple[float, float, float]:
    """R(q) v: body -> world."""
    w, x, y, z = q
    vx, vy, vz = v
    return ((1 - 2 * (y * y + z * z)) * vx + 2 * (x * y - w * z) * vy + 2 * (x * z + w * y) * vz,
            2 * (x * y + w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z - w * x) * vz,
            2 * (x * z - w * y) * vx + 2 * (y * z + w * x) * vy + (1 - 2 * (x * x + y * y)) * vz)


def rotate_inv(q, v) -> tuple[float, float, float]:
    """R(q)^T v: world -> body."""
    return rotate((q[0], -q[1], -q[2], -q[3]), v)


class AttitudeFilter:
    """Quaternion from the gyro, corrected by an error-state Kalman filter per body axis.

    Per axis the error state is [delta, beta]: delta the small angle from the estimate to the
    truth, beta = b - b_hat the gyro-bias error, with delta_dot = -beta + n_gyro and
    beta_dot = n_bias. A measurement is an observed small-angle error (from motion capture, or from
    gravity and the magnetometer) with its variance. After each update the estimated delta is
    rotated into q and beta into the bias, and the error state is reset to zero. The large initial
    bias variance makes the bias converge within seconds; the gains then settle to steady state.
    The axes are treated as uncoupled (small errors), so every step is scalar arithmetic.
    """

    __slots__ = ("q", "bias", "_P", "q_gyro", "q_bias")

    def __init__(self, gyro_noise_rad_s_rthz: float, bias_rw_rad_s2_rthz: float,
                 att_var0_rad2: float = 1e-4, bias_var0: float = 1e-4):
        self.q = (1.0, 0.0, 0.0, 0.0)
        self.bias = (0.0, 0.0, 0.0)
        self.q_gyro = gyro_noise_rad_s_rthz ** 2
        self.q_bias = bias_rw_rad_s2_rthz ** 2
        self._P = [[att_var0_rad2, 0.0, bias_var0] for _ in range(3)]  # [Pdd, Pdb, Pbb] per axis

    def reset(self, q_wxyz, att_var_rad2: float) -> None:
        """Jump onto an absolute attitude with variance `att_var_rad2`, keeping the learnt bias."""
        self.q = quat_normalize(q_wxyz)
        for P in self._P:
            P[0], P[1] = att_var_rad2, 0.0

    def predict(self, gyro_frd, dt_s: float) -> None:
        """Integrate the bias-corrected gyro over dt and grow the error covariance."""
        b = self.bias
        wx, wy, wz = gyro_frd[0] - b[0], gyro_frd[1] - b[1], gyro_frd[2] - b[2]
        h = 0.5 * dt_s
        w, x, y, z = self.q
        self.q = quat_normalize((
            w - h * (x * wx + y * wy + z * wz),
            x + h * (w * wx + y * wz - z * wy),
            y + h * (w * wy + z * wx - x * wz),
            z + h * (w * wz + x * wy - y * wx),
        ))
        qg, qb = self.q_gyro * dt_s, self.q_bias * dt_s
        for P in self._P:
            pdd, pdb, pbb = P
            P[0] = pdd - 2.0 * dt_s * pdb + dt_s * dt_s * pbb + qg
            P[1] = pdb - dt_s * pbb
            P[2] = pbb + qb

    def innovation_variance(self, var_rad2) -> tuple[float, float, float]:
        """Per body axis, the variance of an observed error angle with noise `var_rad2`."""
        var = var_rad2 if isinstance(var_rad2, tuple) else (var_rad2, var_rad2, var_rad2)
        P = self._P
        return (P[0][0] + var[0], P[1][0] + var[1], P[2][0] + var[2])

    @property
    def angle_variance(self) -> tuple[float, float, float]:
        """Variance of the attitude error angle per body axis (rad^2)."""
        P = self._P
        return (P[0][0], P[1][0], P[2][0])

    def correct(self, err_frd, var_rad2) -> None:
        """Fuse an observed error angle per body axis (var_rad2: one variance or three)."""
        var = var_rad2 if isinstance(var_rad2, tuple) else (var_rad2, var_rad2, var_rad2)
        dth = [0.0, 0.0, 0.0]
        b = list(self.bias)
        for i, P in enumerate(self._P):
            pdd, pdb, pbb = P
            s = pdd + var[i]
            k0, k1 = pdd / s, pdb / s
            e = err_frd[i]
            dth[i] = k0 * e
            b[i] += k1 * e  # beta_hat = k1 e and b_hat <- b_hat + beta_hat (k1 < 0: delta_dot = -beta)
            P[0] = (1.0 - k0) * pdd
            P[1] = (1.0 - k0) * pdb
            P[2] = pbb - k1 * pdb
        self.bias = (b[0], b[1], b[2])
        hx, hy, hz = 0.5 * dth[0], 0.5 * dth[1], 0.5 * dth[2]
        w, x, y, z = self.q
        self.q = quat_normalize((w - x * hx - y * hy - z * hz, x + w * hx + y * hz - z * hy,
                                 y + w * hy + z * hx - x * hz, z + w * hz + x * hy - y * hx))

    def error_from_reference(self, q_ref) -> tuple[float, float, float]:
        """Small-angle rotation (body axes) that takes the estimate onto q_ref."""
        w, x, y, z = self.q
        d = quat_mul((w, -x, -y, -z), q_ref)
        s = 2.0 if d[0] >= 0.0 else -2.0
        return (s * d[1], s * d[2], s * d[3])

    def error_from_gravity_mag(self, accel_frd, mag_frd, mag_ned_ref) -> tuple[float, float, float]:
        """Tilt error from the specific force (gravity direction, valid when not accelerating)
        and heading error from the horizontal magnetic field, as a body-axes small angle."""
        ax, ay, az = accel_frd
        n = math.sqrt(ax * ax + ay * ay + az * az)
        ex = ey = ez = 0.0
        if n > 1e-3:
            mx_, my_, mz_ = -ax / n, -ay / n, -az / n  # measured down direction, body axes
            px, py, pz = rotate_inv(self.q, (0.0, 0.0, 1.0))  # predicted down direction
            ex, ey, ez = my_ * pz - mz_ * py, mz_ * px - mx_ * pz, mx_ * py - my_ * px
        if mag_frd is not None:
            mw = rotate(self.q, mag_frd)
            yaw_meas = math.atan2(mw[1], mw[0])  # field azimuth seen through the estimate
            yaw_ref = math.atan2(mag_ned_ref[1], mag_ned_ref[0])
            dyaw = (yaw_meas - yaw_ref + math.pi) % (2 * math.pi) - math.pi
            cx, cy, cz = rotate_inv(self.q, (0.0, 0.0, -dyaw))  # about world down, in body axes
            ex, ey, ez = ex + cx, ey + cy, ez + cz
        return (ex, ey, ez)


class AxisKalman:
    """[p, v] with acceleration input; scalar 2x2 covariance."""

    __slots__ = ("p", "v", "P00", "P01", "P11", "q_acc")

    def __init__(self, q_acc: float, p0: float = 0.0, v0: float = 0.0):
        self.p, self.v = p0, v0
        self.P00, self.P01, self.P11 = 1.0, 0.0, 1.0
        self.q_acc = q_acc * q_acc

    def reset(self, p0: float, v0: float = 0.0, var_p: float = 1e-4, var_v: float = 1e-2) -> None:
        self.p, self.v = p0, v0
        self.P00, self.P01, self.P11 = var_p, 0.0, var_v

    def reset_position(self, p0: float, var_p: float) -> None:
        """Jump the position onto a measurement (variance `var_p`), keeping the velocity."""
        self.p = p0
        self.P00, self.P01 = var_p, 0.0

    def reset_velocity(self, v0: float, var_v: float) -> None:
        self.v = v0
        self.P01, self.P11 = 0.0, var_v

    def predict(self, a: float, dt: float) -> None:
        self.p += self.v * dt + 0.5 * a * dt * dt
        self.v += a * dt
        q = self.q_acc
        P00, P01, P11 = self.P00, self.P01, self.P11
        self.P00 = P00 + dt * (2 * P01 + dt * P11) + 0.25 * dt ** 4 * q
        self.P01 = P01 + dt * P11 + 0.5 * dt ** 3 * q
        self.P11 = P11 + dt * dt * q

    def position_innovation(self, z: float, r_var: float) -> tuple[float, float]:
        """(z - p, its variance P00 + R): what a position measurement would correct."""
        return z - self.p, self.P00 + r_var

    def velocity_innovation(self, z: float, r_var: float) -> tuple[float, float]:
        return z - self.v, self.P11 + r_var

    def correct_position(self, z: float, r_var: float) -> None:
        self.apply_position(*self.position_innovation(z, r_var))

    def apply_position(self, y: float, s: float) -> None:
        """Fuse a position innovation `y` with variance `s` (from `position_innovation`)."""
        k0, k1 = self.P00 / s, self.P01 / s
        self.p += k0 * y
        self.v += k1 * y
        P00, P01, P11 = self.P00, self.P01, self.P11
        self.P00 = (1 - k0) * P00
        self.P01 = (1 - k0) * P01
        self.P11 = P11 - k1 * P01

    def correct_velocity(self, z: float, r_var: float) -> None:
        self.apply_velocity(*self.velocity_innovation(z, r_var))

    def apply_velocity(self, y: float, s: float) -> None:
        k0, k1 = self.P01 / s, self.P11 / s
        self.p += k0 * y
        self.v += k1 * y
        P00, P01, P11 = self.P00, self.P01, self.P11
        self.P00 = P00 - k0 * P01
        self.P01 = P01 - k0 * P11
        self.P11 = (1 - k1) * P11
