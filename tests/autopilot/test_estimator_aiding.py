"""Innovation gating, resets and failover as EKF2 does them: `SourceControl` alone on made-up
innovations, then the estimator on a static vehicle's synthetic sensors (motion capture jumps,
garbage, dropouts, GPS taking over and handing back)."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from autopilot.estimation.aiding import EV_FAIL_US, EV_TIMEOUT_US, SourceControl
from autopilot.estimation.estimator import G_M_S2, MAG_NED_REF_GAUSS, Estimator
from autopilot.estimation.filters import rotate_inv
from autopilot.params import ParamStore

R = 1e-6  # 1 mm motion capture
S = 2e-6
STEP = 10_000  # 100 Hz


def feed(c: SourceControl, t0: int, innovations, in_air: bool = False) -> list[str]:
    return [c.decide(t0 + k * STEP, (y, 0.0, 0.0), (S, S, S), (R, R, R), True, in_air) for k, y in enumerate(innovations)]


def test_inside_the_gate_it_fuses_and_starts_without_a_reset():
    c = SourceControl("ev_pos", 5.0, EV_TIMEOUT_US, EV_FAIL_US, 5)
    assert not c.active
    assert feed(c, 0, [0.001, -0.002, 0.0]) == ["fuse"] * 3
    assert c.active and c.resets == 0 and c.problem is None
    assert c.ratio == pytest.approx(0.0)


def test_a_single_outlier_is_rejected_and_changes_nothing():
    c = SourceControl("ev_pos", 5.0, EV_TIMEOUT_US, EV_FAIL_US, 5)
    assert feed(c, 0, [0.0, 0.0, 5.0, 0.0, 0.0]) == ["fuse", "fuse", "reject", "fuse", "fuse"]
    assert c.active and c.resets == 0


def test_a_consistent_jump_is_taken_after_the_fail_time_by_one_reset():
    c = SourceControl("ev_pos", 5.0, EV_TIMEOUT_US, EV_FAIL_US, 5)
    n = EV_FAIL_US // STEP
    out = feed(c, 0, [0.0] + [0.5] * (n + 5))
    assert out[1:n] == ["reject"] * (n - 1)
    assert out.count("reset") == 1 and out.index("reset") in (n, n + 1)
    assert c.active and c.resets == 1


def test_garbage_is_never_taken_and_stops_the_fusion():
    rng = random.Random(1)
    c = SourceControl("ev_pos", 5.0, EV_TIMEOUT_US, EV_FAIL_US, 5)
    out = feed(c, 0, [0.0] + [rng.uniform(-100, 100) for _ in range(500)])
    assert "reset" not in out and out[1:].count("reject") == 500
    assert not c.active and "fusion failing" in c.problem


def test_a_silent_source_times_out():
    c = SourceControl("ev_pos", 5.0, EV_TIMEOUT_US, EV_FAIL_US, 5)
    feed(c, 0, [0.0])
    c.poll(EV_TIMEOUT_US)
    assert c.active
    c.poll(EV_TIMEOUT_US + STEP)
    assert not c.active and c.problem.startswith("no data for 0.4")


def test_in_the_air_external_vision_has_five_resets():
    c = SourceControl("ev_pos", 5.0, EV_TIMEOUT_US, EV_FAIL_US, 5)
    n = EV_FAIL_US // STEP + 3
    t = 0

    def jump(in_air: bool) -> list[str]:
        """Fused, then a lasting 0.5 m jump; after a reset the (made-up) estimate has followed it."""
        nonlocal t
        out = feed(c, t, [0.0] * 3, in_air)
        t += 3 * STEP
        for _ in range(n):
            out.append(c.decide(t, (0.5 if "reset" not in out else 0.0, 0.0, 0.0), (S, S, S), (R, R, R), True, in_air))
            t += STEP
        return out

    got = [jump(True).count("reset") for _ in range(7)]
    assert got == [1, 1, 1, 1, 1, 0, 0] and c.resets == 5 and not c.active
    c.landed()  # back on the ground, the budget is restored
    assert jump(True).count("reset") == 1 and c.resets == 6


# -- the estimator on a static vehicle -------------------------------------------------------------

IMU_HZ = 500
POS = (1.0, 2.0, -3.0)
HOME = (47.397742, 8.545594, 488.0)


class Static:
    """A static, level vehicle's sensors at the SITL rates; `mocap(k)` returns the pose to send (or None)."""

    def __init__(self, est: Estimator, seed: int = 0):
        self.est = est
        self.rng = np.random.default_rng(seed)
        self.k = 0
        self.states = []

    def run(self, seconds: float, mocap=lambda k: (POS, (1.0, 0.0, 0.0, 0.0)), gps: bool = True) -> None:
        rng = self.rng
        f = rotate_inv((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, -G_M_S2))
        p_hpa = 1013.25 * (1.0 - (HOME[2] - POS[2]) / 44330.0) ** (1.0 / 0.190284)
        for _ in range(int(seconds * IMU_HZ)):
            k = self.k
            self.k += 1
            est = self.est
            est.on_imu(tuple(x + rng.normal(0.0, 0.02) for x in f), tuple(rng.normal(0.0, 0.003, 3)))
            if k % 5 == 0:
                m = mocap(k)
                if m is not None:
                    est.on_mocap(tuple(p + rng.normal(0.0, 0.001) for p in m[0]), m[1])
                est.on_mag(tuple(x + rng.normal(0.0, 0.002) for x in MAG_NED_REF_GAUSS))
            if gps and k % 50 == 0:
                lat = HOME[0] + math.degrees(POS[0] / 6_371_000.0)
                lon = HOME[1] + math.degrees(POS[1] / (6_371_000.0 * math.cos(math.radians(HOME[0]))))
                est.on_gps(lat + rng.normal(0, 3e-7), lon + rng.normal(0, 3e-7), HOME[2] - POS[2] + rng.normal(0, 0.1),
                           tuple(rng.normal(0.0, 0.02, 3)))
            if k % 10 == 0:
                est.on_baro(p_hpa + rng.normal(0.0, 0.012))
            if k % 2 == 0:
                self.states.append(est.update(k * 2000, 0.004))

    @property
    def pos(self):
        return self.states[-1].pos_ned_m


def test_a_motion_capture_spike_is_rejected_and_a_lasting_jump_taken_with_its_delta():
    est = Estimator(ParamStore("tuned"))
    v = Static(est)
    v.run(2.0)
    assert v.pos == pytest.approx(POS, abs=0.01)
    k0 = v.k
    v.run(0.2, mocap=lambda k: ((POS[0] + 10.0, POS[1], POS[2]), (1.0, 0, 0, 0)) if k == k0 + 50 else (POS, (1.0, 0, 0, 0)))
    assert v.pos == pytest.approx(POS, abs=0.01) and est.pos_reset_counter == 0 and est.take_resets() is None
    jumped = (POS[0] + 2.0, POS[1], POS[2])
    v.run(0.9, mocap=lambda k: (jumped, (1.0, 0, 0, 0)))
    assert v.pos == pytest.approx(POS, abs=0.05), "taken before the rejected samples were confirmed"
    v.run(0.5, mocap=lambda k: (jumped, (1.0, 0, 0, 0)))
    assert v.pos == pytest.approx(jumped, abs=0.02) and est.pos_reset_counter == 1
    (dn, de, dd), dyaw = est.take_resets()
    assert dn == pytest.approx(2.0, abs=0.05) and abs(de) < 0.05 and abs(dd) < 0.05 and dyaw == 0.0
    assert any(e.startswith("ev_pos: position reset") for e in est.take_events())


def test_motion_capture_lost_gps_takes_over_and_hands_back_when_it_returns():
    est = Estimator(ParamStore("tuned"))
    v = Static(est)
    v.run(2.0)
    h = est.health(v.k * 2000)
    assert "ev_pos" in h.aiding and "gnss_pos" not in h.aiding
    assert h.source("gnss_pos") is not None and not h.source("gnss_pos").fused  # standby: reported, not fused
    v.run(3.0, mocap=lambda k: None)
    h = est.health(v.k * 2000)
    assert {"gnss_pos", "gnss_vel", "baro_hgt", "grav_mag"} <= set(h.aiding) and "ev_pos" not in h.aiding
    assert h.position_valid and v.pos == pytest.approx(POS, abs=0.5)
    v.run(1.0)
    h = est.health(v.k * 2000)
    assert "ev_pos" in h.aiding and "gnss_pos" not in h.aiding and "baro_hgt" not in h.aiding
    assert v.pos == pytest.approx(POS, abs=0.01)
    events = est.take_events()
    assert "ev_pos fusion stopped: no data for 0.4 s" in events and "gnss_pos fusion started" in events
    assert "gnss_pos fusion stopped: motion capture is back" in events


def test_without_any_position_source_the_position_goes_invalid_after_ekf2s_5_s():
    est = Estimator(ParamStore("tuned"))
    v = Static(est)
    v.run(2.0)
    v.run(4.5, mocap=lambda k: None, gps=False)
    assert est.health(v.k * 2000).position_valid
    v.run(1.0, mocap=lambda k: None, gps=False)
    h = est.health(v.k * 2000)
    assert not h.position_valid and h.dead_reckoning and h.height_valid  # the barometer keeps the height
    assert h.problem == ("position aid lost: no motion capture (ODOMETRY) fused for more than 5 s "
                         "(ev_pos: no data for 0.4 s)")
    assert "baro_hgt" in h.aiding
