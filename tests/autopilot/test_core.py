"""Behaviour of the flight core: module shells wired through the bus and run by the scheduler.

Pinned (autopilot/core.py docstring): disarmed -> zero outputs; armed at a static hover -> the
hover trim on every rotor; loops declared in the order estimator -> CLIK -> position -> attitude ->
joints at the SCH_* rates; the optional feed-forwards act in the right direction; non-finite
targets are refused. A few short closed-loop flights (in-process runner) check that the sign
conventions the unit tests pin are the ones that fly: flipping POS_Y_P, POS_X_P or ATT_Y_P diverges.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.core import FlightCore
from autopilot.kinematics import ArmGeometry, gravity_frd, joint_gravity_torque
from autopilot.params import ParamStore
from autopilot.topics import EeTarget, PositionTarget

P = ParamStore("paper")
STEP_US = 2000  # 500 Hz sensor samples
HOVER_POS = (0.0, 0.0, -1.0)
LEVEL = (1.0, 0.0, 0.0, 0.0)
HOVER_TRIM = P["VEH_MASS_KG"] * 9.80665 / (4.0 * P["CA_ROT_TMAX_N"])  # ~0.5


def fly_static_hover(core: FlightCore, seconds: float = 0.5, q_joints=(0.0, 0.0)):
    """Feed truth and joint samples of a vehicle hovering still; return the last outputs."""
    out = None
    for k in range(int(seconds * 1e6 / STEP_US)):
        t = k * STEP_US
        core.on_joints(t, q_joints, (0.0, 0.0))
        core.on_truth(t, HOVER_POS, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), LEVEL, (0.0, 0.0, 0.0))
        out = core.step(t)
    return out


def test_disarmed_outputs_are_zero():
    """Disarmed: zero rotor commands and joint torques, armed flag false, whatever the state."""
    core = FlightCore(P, "truth")
    out = fly_static_hover(core, 0.1)
    assert out.rotor_cmd == (0.0, 0.0, 0.0, 0.0)
    assert out.joint_tau_nm == (0.0, 0.0)
    assert not out.armed and not out.saturated


def test_armed_static_hover_gives_hover_trim_and_bounded_joint_torques():
    """Armed at a static hover (truth): every rotor near m g / (4 Tmax) ~ 0.5, joint torques bounded."""
    core = FlightCore(P, "truth")
    core.arm()
    for k in range(250):  # 0.5 s
        t = k * STEP_US
        core.on_joints(t, (0.0, 0.0), (0.0, 0.0))
        core.on_truth(t, HOVER_POS, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), LEVEL, (0.0, 0.0, 0.0))
        out = core.step(t)
        assert out.armed
        if k >= 1:
            assert out.rotor_cmd == pytest.approx([HOVER_TRIM] * 4, abs=0.02)
            assert all(abs(tau) <= P["AM_TAU_MAX_NM"] for tau in out.joint_tau_nm)
    assert HOVER_TRIM == pytest.approx(0.5, abs=0.01)
    assert not out.saturated


def test_disarm_after_arm_zeroes_outputs():
    """disarm() returns to zero outputs at once."""
    core = FlightCore(P, "truth")
    core.arm()
    assert max(fly_static_hover(core, 0.1).rotor_cmd) > 0.4
    core.disarm()
    out = core.step(200_000)
    assert out.rotor_cmd == (0.0, 0.0, 0.0, 0.0) and out.joint_tau_nm == (0.0, 0.0) and not out.armed


def test_armed_without_state_commands_nothing():
    """Armed but no state estimate yet: rotors stay at zero (no made-up thrust)."""
    core = FlightCore(P, "estimated")
    core.arm()
    out = core.step(0)
    assert out.rotor_cmd == (0.0, 0.0, 0.0, 0.0)


def test_estimated_hover_with_mocap_gives_hover_trim():
    """EST_AID = 0: IMU + mocap of a static hover through the estimator gives the hover trim."""
    core = FlightCore(P, "estimated")
    core.arm()
    for k in range(1000):  # 2 s
        t = k * STEP_US
        core.on_imu(t, (0.0, 0.0, -9.80665), (0.0, 0.0, 0.0))
        if k % 5 == 0:
            core.on_mocap(t, HOVER_POS, LEVEL)
        core.on_joints(t, (0.0, 0.0), (0.0, 0.0))
        out = core.step(t)
    assert out.rotor_cmd == pytest.approx([HOVER_TRIM] * 4, abs=0.02)
    assert all(math.isfinite(v) for v in out.joint_tau_nm)


def test_tuned_feed_forwards_hold_the_arm_and_trim_its_moment():
    """JNT_GFF cancels joint gravity (tau = -gravity torque); ATT_ARM_FF lifts the front rotors (arm ahead)."""
    core = FlightCore(ParamStore("tuned"), "truth")
    core.arm()
    out = fly_static_hover(core, 0.2)
    g1, g2 = joint_gravity_torque(gravity_frd(LEVEL, 9.80665), (0.0, 0.0), ArmGeometry.from_params(P))
    # Gravity pulls the level links down (positive q lowers a link): the feed-forward holds them up
    assert g1 > 0.0 and g2 > 0.0
    assert out.joint_tau_nm == pytest.approx((-g1, -g2), abs=1e-6)
    # The arm's weight ahead of the centre pitches the body nose down: front rotors 0 and 2 push more
    u = out.rotor_cmd
    assert u[0] > u[1] and u[2] > u[3]
    assert u[0] == pytest.approx(u[2]) and u[1] == pytest.approx(u[3])


def test_loops_declared_in_order_at_param_rates():
    """Loops run estimator -> CLIK -> position -> attitude -> joints, at their SCH_* periods."""
    core = FlightCore(ParamStore(overrides={"SCH_ATT_HZ": 500}), "truth")
    names = [lp.name for lp in core.scheduler.loops]
    assert names == ["estimator", "clik", "position", "attitude", "joint"]
    periods = {lp.name: lp.period_us for lp in core.scheduler.loops}
    assert periods == {"estimator": 4000, "clik": 20000, "position": 20000, "attitude": 2000, "joint": 2000}
    core.arm()  # rebuilt from the same parameters
    fly_static_hover(core, 1.0)
    runs = {lp.name: lp.runs for lp in core.scheduler.loops}
    assert runs == {"estimator": 250, "clik": 50, "position": 50, "attitude": 500, "joint": 500}


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_ee_target_is_refused(bad):
    """set_ee_target with NaN or inf anywhere raises ValueError and leaves the active target unchanged."""
    core = FlightCore(P, "truth")
    good = EeTarget((0.3, 0.0, -1.0), 0.0, 0.0)
    core.set_ee_target(good)
    for target in (EeTarget((bad, 0.0, -1.0)), EeTarget((0.3, 0.0, -1.0), yaw_rad=bad),
                   EeTarget((0.3, 0.0, -1.0), pitch_rad=bad)):
        with pytest.raises(ValueError):
            core.set_ee_target(target)
    assert core.bus.ee_target == good


def test_non_finite_position_target_is_refused():
    """set_position_target with NaN raises ValueError."""
    core = FlightCore(P, "truth")
    with pytest.raises(ValueError):
        core.set_position_target(PositionTarget((math.nan, 0.0, -1.0)))


def test_unknown_state_source_is_refused():
    """FlightCore accepts only the declared state sources."""
    with pytest.raises(ValueError):
        FlightCore(P, "oracle")


# -- short closed-loop flights (in-process runner, ideal state) --------------------------------

def _runner():
    """The in-process runner (package `sim`, formerly `sih`)."""
    try:
        from sim import runner
    except ImportError:  # pragma: no cover - the pre-rename layout
        from sih import runner
    return runner


def _fly(seconds: float, **overrides):
    r = _runner()
    RunConfig, run = r.RunConfig, r.run
    return run(RunConfig(duration_s=seconds, noise=False, state="truth", param_overrides=overrides)).record


def test_paper_gains_hold_a_hover_in_closed_loop():
    """With no target, the paper gains hold the vehicle where it is (< 2 cm), level, near hover trim."""
    r = _runner()
    rec = r.run(r.RunConfig(duration_s=3.0, noise=False, state="truth", targets=[])).record
    for axis in ("quad_n_m", "quad_e_m", "quad_d_m"):
        assert np.all(np.isfinite(rec[axis]))
        assert np.ptp(rec[axis]) < 0.02, axis
    assert np.max(np.abs(rec["quad_roll_rad"])) < math.radians(1.0)
    assert np.max(np.abs(rec["quad_pitch_rad"])) < math.radians(1.0)
    late = rec["time_s"] > 1.0
    for i in range(4):
        assert np.all(np.abs(rec[f"rotor{i}_cmd"][late] - HOVER_TRIM) < 0.05)


def _allow_any_sign(monkeypatch, name: str) -> None:
    """The declared range excludes the flipped sign (that is what these tests justify): widen it here."""
    from dataclasses import replace

    from autopilot.params import DEFS_BY_NAME, ParamError, ParamStore

    with pytest.raises(ParamError, match="outside"):
        ParamStore("paper", {name: -DEFS_BY_NAME[name].default})
    monkeypatch.setitem(DEFS_BY_NAME, name, replace(DEFS_BY_NAME[name], min=-100.0, max=100.0))


@pytest.mark.parametrize("param,flipped", [("POS_Y_P", 10.0), ("POS_X_P", -10.0)])
def test_flipped_position_gain_sign_diverges_in_closed_loop(param, flipped, monkeypatch):
    """The paper's Kp = [10, -10] flies the paper task; either sign flipped runs away within 5 s
    (which is why the parameter's range refuses it)."""
    good = _fly(5.0)
    _allow_any_sign(monkeypatch, param)
    bad = _fly(5.0, **{param: flipped})
    assert good["ee_pos_err_m"][-1] < good["ee_pos_err_m"][0]
    assert np.max(np.abs(np.hypot(good["quad_roll_rad"], good["quad_pitch_rad"]))) < math.radians(3.0)
    assert not (np.nanmax(bad["ee_pos_err_m"]) < 2.0)  # far away (or non-finite)


def test_flipped_yaw_gain_sign_diverges_in_closed_loop(monkeypatch):
    """tau_z = -U_yaw with Kp = -3 keeps the heading; Kp = +3 lets a tiny yaw disturbance grow
    (which is why ATT_Y_P's range refuses it)."""
    good = _fly(10.0)
    _allow_any_sign(monkeypatch, "ATT_Y_P")
    bad = _fly(10.0, ATT_Y_P=3.0)
    assert np.max(np.abs(good["quad_yaw_rad"])) < 1e-3
    assert np.max(np.abs(bad["quad_yaw_rad"])) > 0.1


def test_single_nan_state_sample_does_not_leave_a_permanent_tilt_demand():
    """After one NaN position sample in a static hover, the attitude setpoint returns to level."""
    # Given an armed core hovering on truth
    core = FlightCore(P, "truth")
    core.arm()
    for k in range(500):  # 1 s
        t = k * STEP_US
        pos = (math.nan, 0.0, -1.0) if k == 100 else HOVER_POS  # a position-loop tick at 200 ms
        core.on_joints(t, (0.0, 0.0), (0.0, 0.0))
        core.on_truth(t, pos, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), LEVEL, (0.0, 0.0, 0.0))
        out = core.step(t)
    # Then, long after the bad sample, the demand is level and the rotors are at the hover trim
    sp = core.bus.attitude_sp
    assert abs(sp.roll_rad) < 1e-3 and abs(sp.pitch_rad) < 1e-3
    assert out.rotor_cmd == pytest.approx([HOVER_TRIM] * 4, abs=0.02)


def test_velocity_feed_forward_is_pos_vel_ff_on_body_paths_and_clik_vel_ff_in_end_effector_mode():
    """Decision (autopilot/params.py TUNED, PositionShell): the position loop feeds forward the
    body path's velocity with POS_VEL_FF and the CLIK rate with CLIK_VEL_FF (a quarter in
    `tuned`: the whole rate follows the body's tilt through eq. (14) and made 0.3 m EE steps
    overshoot by 85 mm)."""
    core = FlightCore(ParamStore("tuned"), "truth")
    core.arm()
    clock = iter(range(0, 10**9, STEP_US))

    def fly(seconds: float) -> None:
        for _ in range(int(seconds * 1e6 / STEP_US)):
            t = next(clock)
            core.on_joints(t, (0.0, 0.0), (0.0, 0.0))
            core.on_truth(t, HOVER_POS, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), LEVEL, (0.0, 0.0, 0.0))
            core.step(t)

    core.set_ee_target(EeTarget((0.5, 0.0, -1.9)))
    fly(0.1)
    assert core.position.pid.g.vel_ff == 0.25 == core.params["CLIK_VEL_FF"]
    core.set_position_target(PositionTarget((0.5, 0.0, -2.0), 0.0, 1.0))
    fly(0.1)
    assert core.position.pid.g.vel_ff == 1.0 == core.params["POS_VEL_FF"]
    core.params.set("CLIK_VEL_FF", 0.4)
    core.apply_params()
    core.set_ee_target(EeTarget((0.5, 0.0, -1.9)))
    fly(0.1)
    assert core.position.pid.g.vel_ff == 0.4
