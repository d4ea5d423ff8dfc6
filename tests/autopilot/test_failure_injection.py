"""Failure injection (autopilot.failure_injection), sans-IO: what each failure type does to the
samples and commands that pass the simulator link, and the command's replies.

Pinned: refused (DENIED) while SYS_FAILURE_EN is 0; instance 0 = all, 1..N one (1-based);
UNSUPPORTED for a unit this vehicle lacks or a type that does not apply (motor stuck/wrong act on
ESC telemetry in PX4); DENIED for an instance out of range; `ok` clears. Off withholds samples
(stops a motor, makes a servo limp); stuck repeats the first sample after the injection; garbage
stays within the sensor's full range; wrong is the documented offset; slow passes one sample in
ten (a servo lags); delayed holds samples back 0.3 s (servo 0.1 s); intermittent alternates
0.2-1 s on and off.
"""

from __future__ import annotations

import math

import pytest

from mavlink_dialect import mavlink as M

from autopilot.failure_injection import GARBAGE_RANGE, FailureInjector
from autopilot.params import ParamStore

U, T = M, M  # FAILURE_UNIT_*, FAILURE_TYPE_*


class Core:
    def __init__(self):
        self.calls = []

    def on_imu(self, t, a, g):
        self.calls.append(("imu", t, tuple(a), tuple(g)))

    def on_mag(self, t, m):
        self.calls.append(("mag", t, tuple(m)))

    def on_baro(self, t, p, temp):
        self.calls.append(("baro", t, p, temp))

    def on_mocap(self, t, pos, q):
        self.calls.append(("mocap", t, tuple(pos), tuple(q)))


def injector(enabled: bool = True) -> FailureInjector:
    return FailureInjector(ParamStore("tuned", {"SYS_FAILURE_EN": 1 if enabled else 0}), seed=1)


def test_refused_while_disabled_and_replies_as_px4():
    f = injector(enabled=False)
    r = f.inject(U.FAILURE_UNIT_SENSOR_GPS, T.FAILURE_TYPE_OFF, 0, 0)
    assert r.result == M.MAV_RESULT_DENIED and "SYS_FAILURE_EN" in r.reason and not f.faults
    f = injector()
    assert f.inject(U.FAILURE_UNIT_SENSOR_GPS, T.FAILURE_TYPE_OFF, 0, 0).result == M.MAV_RESULT_ACCEPTED
    assert f.active() == {"gps": "off"}
    r = f.inject(U.FAILURE_UNIT_SENSOR_AIRSPEED, T.FAILURE_TYPE_OFF, 0, 0)
    assert r.result == M.MAV_RESULT_UNSUPPORTED and "airspeed" in r.reason
    r = f.inject(U.FAILURE_UNIT_SYSTEM_MOTOR, T.FAILURE_TYPE_STUCK, 1, 0)
    assert r.result == M.MAV_RESULT_UNSUPPORTED and "ESC telemetry" in r.reason
    r = f.inject(U.FAILURE_UNIT_SYSTEM_MOTOR, T.FAILURE_TYPE_OFF, 5, 0)
    assert r.result == M.MAV_RESULT_DENIED and "4" in r.reason
    assert f.inject(U.FAILURE_UNIT_SYSTEM_MOTOR, T.FAILURE_TYPE_OFF, 2, 0).result == M.MAV_RESULT_ACCEPTED
    assert f.inject(U.FAILURE_UNIT_SYSTEM_SERVO, T.FAILURE_TYPE_STUCK, 0, 0).result == M.MAV_RESULT_ACCEPTED
    assert f.active() == {"gps": "off", "motor 2": "off", "servo 1": "stuck", "servo 2": "stuck"}
    assert f.inject(U.FAILURE_UNIT_SYSTEM_SERVO, T.FAILURE_TYPE_OK, 2, 0).result == M.MAV_RESULT_ACCEPTED
    assert f.inject(U.FAILURE_UNIT_SENSOR_GPS, T.FAILURE_TYPE_OK, 0, 0).result == M.MAV_RESULT_ACCEPTED
    assert f.active() == {"motor 2": "off", "servo 1": "stuck"}
    assert f.inject(math.nan, T.FAILURE_TYPE_OFF, 0, 0).result == M.MAV_RESULT_DENIED


def test_no_failure_passes_everything_through():
    f, core = injector(), Core()
    f.imu(core, 1, (0.0, 0.0, -9.8), (0.1, 0.2, 0.3))
    f.baro(core, 1, 955.0, 20.0)
    assert core.calls == [("imu", 1, (0.0, 0.0, -9.8), (0.1, 0.2, 0.3)), ("baro", 1, 955.0, 20.0)]
    assert f.gps(1, 47.0, 8.0, 488.0, (1.0, 2.0, 3.0)) == (47.0, 8.0, 488.0, 1.0, 2.0, 3.0)
    assert f.outputs(1, (0.5,) * 4, (0.1, -0.1)) == ((0.5,) * 4, (0.1, -0.1))


def test_off_stuck_garbage_and_wrong_on_sensors():
    f, core = injector(), Core()
    f.inject(U.FAILURE_UNIT_SENSOR_ACCEL, T.FAILURE_TYPE_OFF, 1, 0)
    f.imu(core, 1, (0.0, 0.0, -9.8), (0.0, 0.0, 0.0))
    assert core.calls == []  # the core takes accel and gyro together
    f.inject(U.FAILURE_UNIT_SENSOR_ACCEL, T.FAILURE_TYPE_OK, 1, 0)
    f.inject(U.FAILURE_UNIT_SENSOR_MAG, T.FAILURE_TYPE_STUCK, 1, 0)
    for k in range(3):
        f.mag(core, k, (0.2 + k, 0.0, 0.4))
    assert [c[2] for c in core.calls] == [(0.2, 0.0, 0.4)] * 3
    f.inject(U.FAILURE_UNIT_SENSOR_GYRO, T.FAILURE_TYPE_GARBAGE, 1, 0)
    core.calls = []
    for k in range(50):
        f.imu(core, k, (0.0, 0.0, -9.8), (0.0, 0.0, 0.0))
    gyro = [c[3] for c in core.calls]
    lo, hi = GARBAGE_RANGE["gyro"][0]
    assert all(lo <= x <= hi for g in gyro for x in g) and len({g for g in gyro}) == 50
    assert max(abs(x) for g in gyro for x in g) > 10.0  # full scale, not noise
    f.inject(U.FAILURE_UNIT_SENSOR_GPS, T.FAILURE_TYPE_WRONG, 1, 0)
    lat, lon, alt, vn, ve, vd = f.gps(0, 47.0, 8.0, 488.0, (0.0, 0.0, 0.0))
    assert math.radians(lat - 47.0) * 6_371_000 == pytest.approx(20.0, rel=0.01) and lon == 8.0  # 20 m north
    f.inject(U.FAILURE_UNIT_SENSOR_MAG, T.FAILURE_TYPE_WRONG, 1, 0)
    core.calls = []
    f.mag(core, 0, (0.2, 0.0, 0.4))
    m = core.calls[0][2]
    assert math.degrees(math.atan2(m[1], m[0])) == pytest.approx(30.0) and m[2] == 0.4  # a heading error


def test_slow_delayed_and_intermittent_on_a_sensor():
    f, core = injector(), Core()
    f.inject(U.FAILURE_UNIT_SENSOR_BARO, T.FAILURE_TYPE_SLOW, 1, 0)
    for k in range(100):
        f.baro(core, k * 20_000, 955.0, 20.0)
    assert len(core.calls) == 10
    f.inject(U.FAILURE_UNIT_SENSOR_BARO, T.FAILURE_TYPE_DELAYED, 1, 0)
    core.calls = []
    for k in range(50):  # 50 Hz for 1 s, the pressure rising 0.1 hPa a sample
        f.baro(core, k * 20_000, 955.0 + 0.1 * k, 20.0)
    # the first arrives at 0.3 s, and each carries the value of 0.3 s before
    assert core.calls[0][1] == 300_000 and core.calls[0][2] == pytest.approx(955.0)
    assert all(p == pytest.approx(955.0 + 0.1 * (t / 20_000 - 15)) for _, t, p, _ in core.calls)
    f.inject(U.FAILURE_UNIT_SENSOR_VIO, T.FAILURE_TYPE_INTERMITTENT, 1, 0)
    core.calls = []
    for k in range(1000):  # 100 Hz for 10 s
        f.mocap(core, k * 10_000, (0.0, 0.0, -1.0), (1.0, 0.0, 0.0, 0.0))
    got = {c[1] for c in core.calls}
    runs, prev, n = [], None, 0
    for k in range(1000):
        on = k * 10_000 in got
        if on == prev:
            n += 1
        else:
            if prev is not None:
                runs.append(n)
            prev, n = on, 1
    assert 0.3 < len(got) / 1000 < 0.7 and len(runs) >= 8  # on and off in turns
    assert all(20 <= r <= 100 for r in runs[1:])  # each 0.2-1.0 s


def test_motors_and_servos():
    f = injector()
    f.inject(U.FAILURE_UNIT_SYSTEM_MOTOR, T.FAILURE_TYPE_OFF, 3, 0)
    rotor, tau = f.outputs(0, (0.6, 0.6, 0.6, 0.6), (0.2, -0.3))
    assert rotor == (0.6, 0.6, 0.0, 0.6) and tau == (0.2, -0.3) and f.sent == (0, rotor, tau)
    f.inject(U.FAILURE_UNIT_SYSTEM_SERVO, T.FAILURE_TYPE_OFF, 1, 0)
    assert f.outputs(0, (0.6,) * 4, (0.2, -0.3))[1] == (0.0, -0.3)  # joint 1 limp
    f.inject(U.FAILURE_UNIT_SYSTEM_SERVO, T.FAILURE_TYPE_STUCK, 1, 0)
    assert [f.outputs(k, (0.6,) * 4, (0.1 * k, -0.3))[1][0] for k in range(1, 4)] == [0.1] * 3
    f.inject(U.FAILURE_UNIT_SYSTEM_SERVO, T.FAILURE_TYPE_WRONG, 2, 0)
    assert f.outputs(0, (0.6,) * 4, (0.2, -0.3))[1][1] == 0.3  # the wrong sign
    f.inject(U.FAILURE_UNIT_SYSTEM_SERVO, T.FAILURE_TYPE_GARBAGE, 2, 0)
    g = [f.outputs(k, (0.6,) * 4, (0.2, -0.3))[1][1] for k in range(50)]
    tau_max = f.params["AM_TAU_MAX_NM"]
    assert all(-tau_max <= x <= tau_max for x in g) and max(g) - min(g) > tau_max
    f.inject(U.FAILURE_UNIT_SYSTEM_SERVO, T.FAILURE_TYPE_SLOW, 1, 0)
    # a step from 0 to 1 N m: after 0.3 s (the lag) 63 % of it
    out = [f.outputs(k * 2000, (0.6,) * 4, (0.0 if k == 0 else 1.0, 0.0))[1][0] for k in range(151)]
    assert out[150] == pytest.approx(1 - math.exp(-1), abs=0.02)
    f.inject(U.FAILURE_UNIT_SYSTEM_SERVO, T.FAILURE_TYPE_DELAYED, 1, 0)
    out = [f.outputs(k * 2000, (0.6,) * 4, (0.001 * k, 0.0))[1][0] for k in range(100)]
    assert out[10] == 0.0 and out[99] == pytest.approx(0.001 * 49)  # 0.1 s late (50 steps of 2 ms)
