"""End-effector waypoint steps (missions/studies/ee_steps.toml): a 0.3 m step at CLIK_SPEED_MAX
0.5 m/s, sent after the hover the study waits (target_time_s), overshoots by at most 10 mm, and
`target_time_s` sends the step when it says, the end-effector held where it starts until then."""

from __future__ import annotations

import numpy as np
import pytest

from sim.metrics import ee_overshoot_m
from sim.runner import run
from sim.study import StudyError, hover_ee_ned_m, load_study, parse_study, run_config

OVERSHOOT_LIMIT_M = 0.010


def test_target_time_s_sends_the_step_then_and_holds_before():
    study = load_study("ee_steps")
    assert study.fixed["target_time_s"] == 6.0 and study.duration_s == 14.0
    cfg = run_config(study, {"step_azimuth_deg": 90, "step_elevation_deg": 0, "seed": 0})
    ((event),) = cfg.targets
    assert event.time_s == 6.0
    h = hover_ee_ned_m(cfg.inertia, cfg.keyframe)
    assert np.subtract(event.target.pos_ned_m, h) == pytest.approx((0.0, 0.3, 0.0), abs=1e-12)
    # without it, the base scenario's first target time (tuned_estimated: 0 s)
    doc = {"scenario": "tuned_estimated", "set": {"step_m": 0.3}}
    assert run_config(parse_study(doc), {}).targets[0].time_s == 0.0
    for bad in (-1.0, 40.0, float("nan")):
        with pytest.raises(StudyError, match="target_time_s"):
            parse_study({"scenario": "tuned_estimated", "set": {"step_m": 0.3, "target_time_s": bad}})


# The study's worst directions (horizontal: the attitude-estimate error moves the body sideways)
# on the seeds whose estimator start-up overshot most when the step was sent at 0 s (15.5 mm on
# seed 2 north, 13.5 mm on seed 100 east), and a vertical step.
@pytest.mark.parametrize("az, el, seed", [(0, 0, 2), (90, 0, 100), (180, 0, 2), (0, 90, 1)])
def test_ee_step_after_hover_overshoots_at_most_10_mm(az, el, seed):
    study = load_study("ee_steps")
    cfg = run_config(study, {"step_azimuth_deg": az, "step_elevation_deg": el, "seed": seed})
    rec = run(cfg).record
    t = rec["time_s"]
    ee = np.stack([rec["ee_n_m"], rec["ee_e_m"], rec["ee_d_m"]], axis=1)
    target = np.array(cfg.targets[0].target.pos_ned_m)
    held = np.stack([rec["ee_target_n_m"], rec["ee_target_e_m"], rec["ee_target_d_m"]], axis=1)
    hold = (t > 1.0) & (t < 5.99)
    # Held during the hover where the autopilot found the end-effector when it started (the
    # estimate's view of the keyframe pose), then the step went the whole way and stayed there.
    assert np.all(held[hold] == held[100]) and np.linalg.norm(held[100] - target) > 0.29
    # (the estimator's start-up moves it by up to about a centimetre in the first seconds)
    off = np.linalg.norm(ee - held, axis=1)
    assert np.max(off[hold]) < 0.02 and np.max(off[hold & (t > 5.0)]) < 0.005
    assert np.all(held[t >= 6.0] == target)
    assert np.linalg.norm(ee[-1] - target) < 0.003
    over = ee_overshoot_m(rec)
    assert over is not None and 0.0 <= over <= OVERSHOOT_LIMIT_M, over
