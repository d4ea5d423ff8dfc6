"""The paper's task flown in-process: the acceptance numbers of the core issue, as trajectories."""

from __future__ import annotations

import numpy as np
import pytest

from sim.metrics import flight_metrics, settle_time_s
from sim.runner import PAPER_EE_TARGET_NED_M, RunConfig, run


def _at(rec, name, t_s):
    return rec[name][np.searchsorted(rec["time_s"], t_s)]


@pytest.fixture(scope="module")
def paper_run():
    return run(RunConfig(gains="paper", inertia="paper", state="truth", duration_s=120.0, seed=0))


def test_paper_gains_reach_the_target_and_settle_at_the_joint_sag_floor(paper_run):
    """Paper gains and inertia, ideal state: position error -> 0 (<= 1 mm), attitude -> ~2e-3 rad."""
    m = flight_metrics(paper_run.record)
    assert m["ee_pos_err_m"] <= 1e-3
    assert m["ee_att_err_rad"] <= 4e-3
    # The floor is the P-only joint loop sagging under the arm's weight, as the paper shows.
    assert 1.5e-3 < m["ee_att_err_rad"]
    assert paper_run.rotor_saturation_after_1s_frac == 0.0


def test_paper_gains_give_the_papers_slow_oscillatory_approach(paper_run):
    """The printed gains are slow (poles near -0.07 +- 0.10j): ~11 cm left at 30 s, y overshoots."""
    rec = paper_run.record
    assert 0.05 < _at(rec, "ee_pos_err_m", 30.0) < 0.2
    y_paper_max = float(np.max(-rec["quad_e_m"]))
    assert 0.55 < y_paper_max < 0.7  # overshoot beyond the 0.5 m reference
    m = flight_metrics(rec)
    assert 40.0 < m["t_settle_1cm_s"] < 90.0
    assert m["max_tilt_deg"] < 2.0


def test_end_effector_ends_at_the_papers_target(paper_run):
    rec = paper_run.record
    end = np.array([rec["ee_n_m"][-1], rec["ee_e_m"][-1], rec["ee_d_m"][-1]])
    np.testing.assert_allclose(end, PAPER_EE_TARGET_NED_M, atol=1e-3)
    # Quadrotor took the bulk of the motion: (0.5, -0.5, -1.5) NED, within the arm's share.
    quad = np.array([rec["quad_n_m"][-1], rec["quad_e_m"][-1], rec["quad_d_m"][-1]])
    np.testing.assert_allclose(quad, [0.5, -0.5, -1.5], atol=0.02)


def test_tuned_gains_on_the_realistic_vehicle_settle_fast():
    """Tuned gains, realistic inertia and 20 ms rotor lag, ideal state: <1 cm by 5 s, <1 mm by 15 s."""
    r = run(RunConfig(gains="tuned", inertia="realistic", state="truth", duration_s=20.0))
    m = flight_metrics(r.record)
    assert m["t_settle_1cm_s"] is not None and m["t_settle_1cm_s"] <= 5.0
    assert m["t_settle_1mm_s"] is not None and m["t_settle_1mm_s"] <= 15.0
    assert m["max_tilt_deg"] < 10.0
    assert r.rotor_saturation_after_1s_frac == 0.0


def test_tuned_gains_with_the_estimator_and_sensor_noise():
    """Estimated state (IMU + motion capture, default noise): <1 cm by 6 s, mean error of the last
    10 s of a 40 s flight <= 2 mm."""
    r = run(RunConfig(gains="tuned", inertia="realistic", state="estimated", duration_s=40.0, seed=0))
    m = flight_metrics(r.record, window_s=10.0)
    assert m["t_settle_1cm_s"] is not None and m["t_settle_1cm_s"] <= 6.0
    assert m["ee_pos_err_mean_last_m"] <= 2e-3
    # The estimate itself stays within a few millimetres of the truth.
    assert np.nanmax(r.record["est_pos_err_m"][r.record["time_s"] > 5.0]) < 5e-3


def test_same_seed_gives_identical_runs_and_another_seed_does_not():
    cfg = dict(gains="tuned", inertia="realistic", state="estimated", duration_s=3.0)
    a, b = run(RunConfig(seed=7, **cfg)), run(RunConfig(seed=7, **cfg))
    assert a.record.keys() == b.record.keys()
    for k in a.record:
        np.testing.assert_array_equal(a.record[k], b.record[k], err_msg=k)
    ma, mb = flight_metrics(a.record), flight_metrics(b.record)
    assert ma == mb
    c = run(RunConfig(seed=8, **cfg))
    assert not np.array_equal(a.record["ee_n_m"], c.record["ee_n_m"])


def test_settle_time_is_the_first_time_after_which_the_error_stays_below():
    t = np.arange(10.0)
    e = np.array([5, 3, 0.5, 2, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4])
    assert settle_time_s(t, e, 1.0) == 4.0
    assert settle_time_s(t, e, 0.3) is None
    assert settle_time_s(t, np.full(10, 0.1), 1.0) == 0.0
