"""Sensor models: seeded noise, bias and quantisation on top of MuJoCo's ideal readings.

Every reading leaves here in MAVLink's frames (NED world, FRD body) and units (m/s^2 specific
force, rad/s, gauss, hPa, degC, degrees and metres for GPS). Each sensor draws from its own
random stream, spawned from one seed, so switching one sensor's noise off leaves the others'
sequences unchanged and two runs with the same seed are identical.

Noise defaults (README.md beside the model gives the sources):
IMU a calibrated, vibration-isolated MEMS unit (below the ADIS16448 values of PX4's Gazebo
plugin, see the model README), mocap about 1 mm / 0.5 deg (an indoor lab),
GPS near Gazebo's with PX4's default home, a 14-bit absolute encoder on each joint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from itertools import chain, repeat
from typing import Iterator, NamedTuple

import numpy as np

EARTH_RADIUS_M = 6_371_000.0
G_M_S2 = 9.80665
# ISA troposphere
P0_HPA = 1013.25
T0_K = 288.15
LAPSE_K_M = 0.0065
BARO_EXP = G_M_S2 * 0.0289644 / (8.31446 * LAPSE_K_M)
_new = tuple.__new__


@dataclass(frozen=True)
class NoiseConfig:
    """1-sigma values; `enabled=False` turns every sensor's noise and bias off at once."""

    enabled: bool = True
    accel_noise_m_s2: float = 0.02
    accel_bias_m_s2: float = 0.02  # constant turn-on bias, drawn per axis
    gyro_noise_rad_s: float = 0.003
    gyro_bias_rad_s: float = 0.003
    mag_noise_gauss: float = 0.002
    baro_noise_hpa: float = 0.012  # about 0.1 m of altitude
    gps_pos_noise_m: float = 0.05
    gps_alt_noise_m: float = 0.10
    gps_vel_noise_m_s: float = 0.02
    mocap_pos_noise_m: float = 0.001
    mocap_att_noise_rad: float = math.radians(0.5)
    joint_vel_noise_rad_s: float = 0.005
    joint_counts_per_rev: int = 16384  # 14-bit absolute encoder; 0 = no quantisation


@dataclass(frozen=True)
class SensorRates:
    """Rates in Hz; each must divide the sensor step rate (the IMU rate)."""

    imu_hz: int = 500
    mag_hz: int = 100
    baro_hz: int = 50
    gps_hz: int = 10
    mocap_hz: int = 100
    joints_hz: int = 500


@dataclass(frozen=True)
class SensorConfig:
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    rates: SensorRates = field(default_factory=SensorRates)
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0
    gps_enabled: bool = True
    mocap_enabled: bool = True

    def without_noise(self) -> "SensorConfig":
        return replace(self, noise=replace(self.noise, enabled=False))


class ImuReading(NamedTuple):
    accel_frd_m_s2: tuple[float, float, float]
    gyro_frd_rad_s: tuple[float, float, float]


class MagReading(NamedTuple):
    mag_frd_gauss: tuple[float, float, float]


class BaroReading(NamedTuple):
    pressure_hpa: float
    temperature_degc: float
    pressure_alt_m: float


class GpsReading(NamedTuple):
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    vel_ned_m_s: tuple[float, float, float]
    eph_m: float
    epv_m: float
    fix_type: int
    satellites: int


class MocapReading(NamedTuple):
    pos_ned_m: tuple[float, float, float]
    q_wxyz: tuple[float, float, float, float]  # body FRD -> NED


class JointReading(NamedTuple):
    q_rad: tuple[float, float]
    qdot_rad_s: tuple[float, float]


NOISE_BLOCK = 4096  # standard normal numbers drawn per numpy call


def gaussian_scalars(rng: np.random.Generator, scale: float) -> Iterator[float]:
    """Endless `scale`-sigma normal numbers, drawn from `rng` in blocks of NOISE_BLOCK (one numpy
    call per block, not one per sample); `next()` on it runs in C except once per block."""
    return chain.from_iterable((rng.standard_normal(NOISE_BLOCK) * scale).tolist() for _ in repeat(None))


def gaussian_triples(rng: np.random.Generator, scale: float) -> Iterator[tuple[float, float, float]]:
    """Endless (x, y, z) noise triples: each block of `gaussian_scalars`'s draws cut into
    consecutive triples, the block's last NOISE_BLOCK % 3 numbers unused (a triple never spans two
    blocks). A stream gives either scalars or triples, never both, so its sequence is fixed by its
    seed alone."""
    def blocks():
        while True:
            it = iter((rng.standard_normal(NOISE_BLOCK) * scale).tolist())
            yield zip(it, it, it)

    return chain.from_iterable(blocks())


def pressure_hpa_at(alt_msl_m: float) -> float:
    return P0_HPA * (1.0 - LAPSE_K_M * alt_msl_m / T0_K) ** BARO_EXP


def temperature_degc_at(alt_msl_m: float) -> float:
    return T0_K - LAPSE_K_M * alt_msl_m - 273.15


def ned_to_lat_lon(n_m: float, e_m: float, lat0_deg: float, lon0_deg: float) -> tuple[float, float]:
    """Local tangent plane -> geodetic (spherical earth, equirectangular: error < 1 mm within 1 km)."""
    lat = lat0_deg + math.degrees(n_m / EARTH_RADIUS_M)
    lon = lon0_deg + math.degrees(e_m / (EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))))
    return lat, lon


class SensorSuite:
    """Turns ideal readings (already in NED/FRD) into noisy sensor readings.

    Each sensor's noise is an endless iterator of its own stream (`gaussian_triples` or
    `gaussian_scalars`; a constant zero one when that noise is off): every model runs at its
    sensor's rate, the IMU's and the joints' every sensor step."""

    def __init__(self, config: SensorConfig, seed: int):
        self.config = config
        n = config.noise
        streams = np.random.SeedSequence(seed).spawn(12)
        rngs = [np.random.Generator(np.random.PCG64(s)) for s in streams]
        on = n.enabled

        def triples(i: int, scale: float) -> Iterator[tuple[float, float, float]]:
            return gaussian_triples(rngs[i], scale) if on and scale > 0.0 else repeat((0.0, 0.0, 0.0))

        def scalars(i: int, scale: float) -> Iterator[float]:
            return gaussian_scalars(rngs[i], scale) if on and scale > 0.0 else repeat(0.0)

        self._accel = triples(0, n.accel_noise_m_s2)
        self._gyro = triples(1, n.gyro_noise_rad_s)
        self._mag = triples(2, n.mag_noise_gauss)
        self._baro = scalars(3, n.baro_noise_hpa)
        self._gps_pos = triples(4, n.gps_pos_noise_m)
        self._gps_alt = scalars(5, n.gps_alt_noise_m)
        self._gps_vel = triples(6, n.gps_vel_noise_m_s)
        self._mocap_pos = triples(7, n.mocap_pos_noise_m)
        self._mocap_att = triples(8, n.mocap_att_noise_rad)
        self._joint_vel = scalars(9, n.joint_vel_noise_rad_s)
        bias = rngs[10]
        if on:
            self.accel_bias_m_s2 = tuple((bias.standard_normal(3) * n.accel_bias_m_s2).tolist())
            self.gyro_bias_rad_s = tuple((bias.standard_normal(3) * n.gyro_bias_rad_s).tolist())
        else:
            self.accel_bias_m_s2 = (0.0, 0.0, 0.0)
            self.gyro_bias_rad_s = (0.0, 0.0, 0.0)
        cpr = n.joint_counts_per_rev if on else 0
        self._joint_lsb_rad = 2.0 * math.pi / cpr if cpr > 0 else 0.0

    # (readings built with tuple.__new__: a NamedTuple's own constructor is a Python call, and
    # the IMU's and the joints' run every sensor step)
    def imu(self, accel_frd, gyro_frd) -> ImuReading:
        nax, nay, naz = next(self._accel)
        ngx, ngy, ngz = next(self._gyro)
        bax, bay, baz = self.accel_bias_m_s2
        bgx, bgy, bgz = self.gyro_bias_rad_s
        return _new(ImuReading, (
            (accel_frd[0] + bax + nax, accel_frd[1] + bay + nay, accel_frd[2] + baz + naz),
            (gyro_frd[0] + bgx + ngx, gyro_frd[1] + bgy + ngy, gyro_frd[2] + bgz + ngz),
        ))

    def mag(self, mag_frd) -> MagReading:
        nx, ny, nz = next(self._mag)
        return _new(MagReading, ((mag_frd[0] + nx, mag_frd[1] + ny, mag_frd[2] + nz),))

    def baro(self, alt_msl_m: float) -> BaroReading:
        p = pressure_hpa_at(alt_msl_m) + next(self._baro)
        return _new(BaroReading, (p, temperature_degc_at(alt_msl_m), alt_msl_m))

    def gps(self, pos_ned_m, vel_ned_m_s) -> GpsReading:
        c = self.config
        dn, de, _ = next(self._gps_pos)
        lat, lon = ned_to_lat_lon(pos_ned_m[0] + dn, pos_ned_m[1] + de, c.home_lat_deg, c.home_lon_deg)
        alt = c.home_alt_m - pos_ned_m[2] + next(self._gps_alt)
        nx, ny, nz = next(self._gps_vel)
        vel = (vel_ned_m_s[0] + nx, vel_ned_m_s[1] + ny, vel_ned_m_s[2] + nz)
        return _new(GpsReading, (lat, lon, alt, vel, 1.0, 1.5, 3, 10))  # eph 1 m, epv 1.5 m, 3D fix, 10 satellites

    def mocap(self, pos_ned_m, q_wxyz) -> MocapReading:
        nx, ny, nz = next(self._mocap_pos)
        rx, ry, rz = next(self._mocap_att)
        # Small rotation error applied on the body side: q * exp(r/2).
        w, x, y, z = q_wxyz
        hx, hy, hz = 0.5 * rx, 0.5 * ry, 0.5 * rz
        qw = w - x * hx - y * hy - z * hz
        qx = x + w * hx + y * hz - z * hy
        qy = y + w * hy + z * hx - x * hz
        qz = z + w * hz + x * hy - y * hx
        inv = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        return _new(MocapReading, (
            (pos_ned_m[0] + nx, pos_ned_m[1] + ny, pos_ned_m[2] + nz),
            (qw * inv, qx * inv, qy * inv, qz * inv),
        ))

    def joints(self, q_rad, qdot_rad_s) -> JointReading:
        lsb = self._joint_lsb_rad
        if lsb > 0.0:
            q = (round(q_rad[0] / lsb) * lsb, round(q_rad[1] / lsb) * lsb)
        else:
            q = (q_rad[0], q_rad[1])
        nv = self._joint_vel
        return _new(JointReading, (q, (qdot_rad_s[0] + next(nv), qdot_rad_s[1] + next(nv))))
