"""Estimator shells: sensor samples in, `VehicleState` out, at the estimator rate.

`Estimator` fuses the IMU with motion capture (EST_AID = 0, the indoor lab default) or with GPS,
barometer and magnetometer (EST_AID = 1). `TruthSource` publishes ground truth instead; it is
simulation-only (the sim link refuses it on a link that is not a simulator).

IMU samples arriving between two estimator runs are averaged; slower measurements are applied
at the next run after they arrive.
"""

from __future__ import annotations

import math

from autopilot.estimation.filters import AttitudeFilter, AxisKalman, rotate
from autopilot.kinematics import quat_to_euler_zyx
from autopilot.params import ParamStore
from autopilot.topics import VehicleState

G_M_S2 = 9.80665
EARTH_RADIUS_M = 6_371_000.0
# WMM field at PX4's default home, gauss, NED (the magnetometer's reference direction).
MAG_NED_REF_GAUSS = (0.2137, 0.0112, 0.4295)


class Estimator:
    def __init__(self, params: ParamStore):
        self.aid = int(params["EST_AID"])
        self.att = AttitudeFilter(params["EST_GYR_NOISE"], params["EST_GB_RW"],
                                  att_var0_rad2=params["EST_MOCAP_ATT"] ** 2, bias_var0=params["EST_GB_INIT"] ** 2)
        self.r_mocap_att = params["EST_MOCAP_ATT"] ** 2
        self.r_grav = params["EST_GRAV_NOISE"] ** 2
        q_acc = params["EST_ACC_NOISE"]
        self.axes = (AxisKalman(q_acc), AxisKalman(q_acc), AxisKalman(q_acc))
        self.r_mocap = params["EST_MOCAP_NOISE"] ** 2
        self.r_gps = params["EST_GPS_NOISE"] ** 2
        self.r_gps_v = params["EST_GPSV_NOISE"] ** 2
        self.r_baro = params["EST_BARO_NOISE"] ** 2
        self.acc_lp_hz = params["EST_ACC_LP_HZ"]
        self.initialized = False
        self._acc_sum = [0.0, 0.0, 0.0]
        self._gyro_sum = [0.0, 0.0, 0.0]
        self._n = 0
        self._last_accel = (0.0, 0.0, -G_M_S2)
        self._last_gyro = (0.0, 0.0, 0.0)
        self._mocap = None
        self._gps = None
        self._baro_alt_m = None
        self._mag = None
        self._home = None  # (lat, lon, alt) of the local origin, from the first GPS fix
        self._baro_offset_m = None
        self._acc_f = (0.0, 0.0, 0.0)

    # -- inputs ------------------------------------------------------------------------------
    def on_imu(self, accel_frd, gyro_frd) -> None:
        s, g = self._acc_sum, self._gyro_sum
        s[0] += accel_frd[0]; s[1] += accel_frd[1]; s[2] += accel_frd[2]  # noqa: E702
        g[0] += gyro_frd[0]; g[1] += gyro_frd[1]; g[2] += gyro_frd[2]  # noqa: E702
        self._n += 1

    def on_mocap(self, pos_ned_m, q_wxyz) -> None:
        self._mocap = (pos_ned_m, q_wxyz)

    def on_gps(self, lat_deg, lon_deg, alt_msl_m, vel_ned_m_s) -> None:
        self._gps = (lat_deg, lon_deg, alt_msl_m, vel_ned_m_s)

    def on_baro(self, pressure_hpa: float) -> None:
        self._baro_alt_m = 44330.0 * (1.0 - (pressure_hpa / 1013.25) ** 0.190284)

    def on_mag(self, mag_frd_gauss) -> None:
        self._mag = mag_frd_gauss

    # -- update ------------------------------------------------------------------------------
    def _initialize(self) -> bool:
        if self.aid == 0:
            if self._mocap is None:
                return False
            pos, q = self._mocap
            self.att.q = tuple(q)
            for ax, p in zip(self.axes, pos):
                ax.reset(p)
            return True
        if self._gps is None or self._mag is None or self._baro_alt_m is None:
            return False
        lat, lon, alt, vel = self._gps
        self._home = (lat, lon, alt)
        self._baro_offset_m = self._baro_alt_m
        f = self._last_accel
        roll = math.atan2(-f[1], -f[2])
        pitch = math.atan2(f[0], math.sqrt(f[1] * f[1] + f[2] * f[2]))
        cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
        m = self._mag
        mx = m[0] * cp + m[1] * sr * sp + m[2] * cr * sp
        my = m[1] * cr - m[2] * sr
        yaw = math.atan2(-my, mx) + math.atan2(MAG_NED_REF_GAUSS[1], MAG_NED_REF_GAUSS[0])
        cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
        c2, s2 = math.cos(pitch / 2), math.sin(pitch / 2)
        c1, s1 = math.cos(roll / 2), math.sin(roll / 2)
        self.att.q = (c1 * c2 * cy + s1 * s2 * sy, s1 * c2 * cy - c1 * s2 * sy,
                      c1 * s2 * cy + s1 * c2 * sy, c1 * c2 * sy - s1 * s2 * cy)
        for ax, v in zip(self.axes, vel):
            ax.reset(0.0, v, var_p=1.0, var_v=0.1)
        self._gps = None
        return True

    def update(self, time_us: int, dt_s: float) -> VehicleState | None:
        n = self._n
        if n:
            inv = 1.0 / n
            s, g = self._acc_sum, self._gyro_sum
            self._last_accel = (s[0] * inv, s[1] * inv, s[2] * inv)
            self._last_gyro = (g[0] * inv, g[1] * inv, g[2] * inv)
            s[0] = s[1] = s[2] = g[0] = g[1] = g[2] = 0.0
            self._n = 0
        if not self.initialized:
            self.initialized = self._initialize()
            if not self.initialized:
                return None
        att = self.att
        att.predict(self._last_gyro, dt_s)
        if self.aid == 0:
            if self._mocap is not None:
                att.correct(att.error_from_reference(self._mocap[1]), self.r_mocap_att)
        else:
            att.correct(att.error_from_gravity_mag(self._last_accel, self._mag, MAG_NED_REF_GAUSS), self.r_grav)
            self._mag = None
        q = att.q
        fa = self._last_accel
        a_w = rotate(q, fa)
        acc = (a_w[0], a_w[1], a_w[2] + G_M_S2)
        for ax, a in zip(self.axes, acc):
            ax.predict(a, dt_s)
        if self.aid == 0:
            if self._mocap is not None:
                for ax, p in zip(self.axes, self._mocap[0]):
                    ax.correct_position(p, self.r_mocap)
                self._mocap = None
        else:
            if self._gps is not None:
                lat, lon, alt, vel = self._gps
                lat0, lon0, alt0 = self._home
                n_m = math.radians(lat - lat0) * EARTH_RADIUS_M
                e_m = math.radians(lon - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
                for ax, p in zip(self.axes, (n_m, e_m, -(alt - alt0))):
                    ax.correct_position(p, self.r_gps)
                for ax, v in zip(self.axes, vel):
                    ax.correct_velocity(v, self.r_gps_v)
                self._gps = None
            if self._baro_alt_m is not None:
                self.axes[2].correct_position(-(self._baro_alt_m - self._baro_offset_m), self.r_baro)
                self._baro_alt_m = None
        if self.acc_lp_hz > 0.0:
            k = 1.0 - math.exp(-2.0 * math.pi * self.acc_lp_hz * dt_s)
            f = self._acc_f
            self._acc_f = (f[0] + k * (acc[0] - f[0]), f[1] + k * (acc[1] - f[1]), f[2] + k * (acc[2] - f[2]))
        else:
            self._acc_f = acc
        yaw, pitch, roll = quat_to_euler_zyx(q)
        b = att.bias
        gy = self._last_gyro
        x, y, z = self.axes
        return VehicleState(time_us, (x.p, y.p, z.p), (x.v, y.v, z.v), self._acc_f, q, yaw, pitch, roll,
                            (gy[0] - b[0], gy[1] - b[1], gy[2] - b[2]))


class TruthSource:
    """Ground truth as the state estimate (simulation only)."""

    def __init__(self) -> None:
        self._truth = None

    def on_truth(self, pos_ned_m, vel_ned_m_s, acc_ned_m_s2, q_wxyz, omega_frd_rad_s) -> None:
        self._truth = (pos_ned_m, vel_ned_m_s, acc_ned_m_s2, q_wxyz, omega_frd_rad_s)

    def update(self, time_us: int, dt_s: float) -> VehicleState | None:
        t = self._truth
        if t is None:
            return None
        yaw, pitch, roll = quat_to_euler_zyx(t[3])
        return VehicleState(time_us, tuple(t[0]), tuple(t[1]), tuple(t[2]), tuple(t[3]), yaw, pitch, roll, tuple(t[4]))
