"""Boundary checks of the simulator link's samples: what a sensor can physically report.

Each check takes the decoded message and returns None when the values are usable, else the reason
(a short text naming the field and what is wrong with it). The sim link drops what fails, counts
it (`autopilot.incidents`) and marks the sensor unhealthy; nothing that fails here reaches the
estimator. The limits are the widest full-scale ranges of the sensors PX4 supports, so a real
reading is never refused and a value no sensor can produce always is:

| value | limit | why |
|---|---|---|
| accelerometer | +-32 g per axis | ICM-20649, the widest-range IMU PX4 drives (most are 16 g) |
| gyroscope | +-4000 deg/s per axis | ICM-20649 |
| magnetometer | +-16 gauss per axis | LIS3MDL / IST8310 full scale (the earth's field is 0.25-0.65) |
| barometer | 10..1200 hPa, -60..100 degC | MS5611 range (about 31 km above to 1.6 km below sea level) |
| GPS | lat +-90, lon +-180 deg, -1 km..50 km AMSL | the earth and PX4's GPS drivers |
| motion capture | +-10 km per axis, unit quaternion (norm 0.9..1.1) | any lab or outdoor VIO frame |
| joint encoders | +-pi rad (absolute encoder), +-100 rad/s | the arm's servos turn far below that |
| ground truth | finite, +-1000 km, unit quaternion | simulation only |

Non-finite values (NaN, Inf) fail everywhere, except where MAVLink defines NaN as "not sent"
(ODOMETRY velocities, the unused joint slots, HIL_SENSOR fields of a group that is not updated).
"""

from __future__ import annotations

import math

G_M_S2 = 9.80665
ACCEL_MAX_M_S2 = 32 * G_M_S2
GYRO_MAX_RAD_S = math.radians(4000.0)
MAG_MAX_GAUSS = 16.0
PRESSURE_HPA = (10.0, 1200.0)
TEMPERATURE_DEGC = (-60.0, 100.0)
GPS_ALT_M = (-1000.0, 50_000.0)
MOCAP_POS_MAX_M = 10_000.0
QUAT_NORM = (0.9, 1.1)
JOINT_Q_MAX_RAD = math.pi
JOINT_QDOT_MAX_RAD_S = 100.0
TRUTH_POS_MAX_M = 1_000_000.0


def _bad_vector(name: str, values, limit: float) -> str | None:
    lo = -limit
    for v in values:
        if not lo <= v <= limit:  # NaN compares false too: one test per value on the good path
            return f"{name} not finite" if not math.isfinite(v) else f"{name} {v:.6g} beyond +-{limit:.6g}"
    return None


def _bad_range(name: str, v: float, lo: float, hi: float) -> str | None:
    if not math.isfinite(v):
        return f"{name} not finite"
    if not lo <= v <= hi:
        return f"{name} {v:.6g} outside {lo:g}..{hi:g}"
    return None


_QUAT_NORM2 = (QUAT_NORM[0] ** 2, QUAT_NORM[1] ** 2)


def bad_quaternion(name: str, q) -> str | None:
    w, x, y, z = q
    n2 = w * w + x * x + y * y + z * z
    if _QUAT_NORM2[0] <= n2 <= _QUAT_NORM2[1]:  # false for NaN and Inf as well
        return None
    if not all(math.isfinite(c) for c in q):
        return f"{name} not finite"
    return f"{name} norm {math.sqrt(n2):.6g} is not 1"


def bad_accel_gyro(acc, gyr) -> str | None:
    """The IMU sample as vectors (the sim link checks the tuples it then hands on)."""
    a0, a1, a2 = acc
    g0, g1, g2 = gyr
    la, lg = ACCEL_MAX_M_S2, GYRO_MAX_RAD_S
    if -la <= a0 <= la and -la <= a1 <= la and -la <= a2 <= la and -lg <= g0 <= lg and -lg <= g1 <= lg \
            and -lg <= g2 <= lg:  # the good path: one comparison chain (false for NaN and Inf)
        return None
    return _bad_vector("accel", acc, la) or _bad_vector("gyro", gyr, lg)


def bad_imu(m) -> str | None:
    return bad_accel_gyro((m.xacc, m.yacc, m.zacc), (m.xgyro, m.ygyro, m.zgyro))


def bad_mag_vector(mag) -> str | None:
    m0, m1, m2 = mag
    lim = MAG_MAX_GAUSS
    if -lim <= m0 <= lim and -lim <= m1 <= lim and -lim <= m2 <= lim:
        return None
    return _bad_vector("mag", mag, lim)


def bad_mag(m) -> str | None:
    return bad_mag_vector((m.xmag, m.ymag, m.zmag))


def bad_baro(m) -> str | None:
    return (_bad_range("abs_pressure", m.abs_pressure, *PRESSURE_HPA)
            or _bad_range("temperature", m.temperature, *TEMPERATURE_DEGC))


def bad_gps(m) -> str | None:
    """HIL_GPS: degE7, mm and cm/s integers (so always finite); lat/lon/alt must be on the earth."""
    if not -900_000_000 <= m.lat <= 900_000_000:
        return f"lat {m.lat * 1e-7:.7g} outside +-90 deg"
    if not -1_800_000_000 <= m.lon <= 1_800_000_000:
        return f"lon {m.lon * 1e-7:.7g} outside +-180 deg"
    return _bad_range("alt", m.alt * 1e-3, *GPS_ALT_M)


def bad_odometry(m) -> str | None:
    return _bad_vector("position", (m.x, m.y, m.z), MOCAP_POS_MAX_M) or bad_quaternion("q", m.q)


def bad_joints(position, velocity) -> str | None:
    if len(position) == 2 and len(velocity) == 2:
        q0, q1 = position
        v0, v1 = velocity
        lq, lv = JOINT_Q_MAX_RAD, JOINT_QDOT_MAX_RAD_S
        if -lq <= q0 <= lq and -lq <= q1 <= lq and -lv <= v0 <= lv and -lv <= v1 <= lv:
            return None  # the good path (every step): one comparison chain, false for NaN and Inf
    return (_bad_vector("joint position", position, JOINT_Q_MAX_RAD)
            or _bad_vector("joint velocity", velocity, JOINT_QDOT_MAX_RAD_S))


def _within3(v, limit: float) -> bool:
    x, y, z = v[0], v[1], v[2]
    return -limit <= x <= limit and -limit <= y <= limit and -limit <= z <= limit


def bad_ground_truth(m) -> str | None:
    return bad_ground_truth_values(m.position, m.velocity, m.acceleration, m.q, m.angular_velocity)


def bad_ground_truth_values(p, v, a, q, w) -> str | None:
    """SIM_GROUND_TRUTH's vectors as the sim link hands them on (position, velocity,
    acceleration, quaternion, angular velocity)."""
    p0, p1, p2 = p
    v0, v1, v2 = v
    a0, a1, a2 = a
    w0, w1, w2 = w
    qw, qx, qy, qz = q
    n2 = qw * qw + qx * qx + qy * qy + qz * qz
    lp = TRUTH_POS_MAX_M
    if -lp <= p0 <= lp and -lp <= p1 <= lp and -lp <= p2 <= lp and -1e4 <= v0 <= 1e4 and -1e4 <= v1 <= 1e4 \
            and -1e4 <= v2 <= 1e4 and -1e5 <= a0 <= 1e5 and -1e5 <= a1 <= 1e5 and -1e5 <= a2 <= 1e5 \
            and -1e3 <= w0 <= 1e3 and -1e3 <= w1 <= 1e3 and -1e3 <= w2 <= 1e3 and _QUAT_NORM2[0] <= n2 <= _QUAT_NORM2[1]:
        return None  # the good path: one comparison chain, false for NaN and Inf (the checks below say what failed)
    return (_bad_vector("position", p, TRUTH_POS_MAX_M)
            or _bad_vector("velocity", v, 1e4) or _bad_vector("acceleration", a, 1e5)
            or bad_quaternion("q", q) or _bad_vector("angular velocity", w, 1e3))


def bad_hil_state_quaternion(m) -> str | None:
    if not (-900_000_000 <= m.lat <= 900_000_000 and -1_800_000_000 <= m.lon <= 1_800_000_000):
        return "lat/lon outside the earth"
    return (bad_quaternion("attitude_quaternion", m.attitude_quaternion)
            or _bad_vector("angular velocity", (m.rollspeed, m.pitchspeed, m.yawspeed), 1e3))
