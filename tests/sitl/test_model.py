"""Smoke tests of the MuJoCo model, its presets and the plant's sensors (fast).

World x north, y west, z up; body FLU. README.md beside the MJCF gives every number's source.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from sitl.frames import vec_world_to_ned
from sitl.model.presets import (
    ARM_JOINTS,
    PRESETS,
    ROTOR_ACTUATORS,
    SERVO_ACTUATORS,
    build_model,
    build_spec,
    get_preset,
)
from sitl.plant import Plant
from sitl.sensors import NoiseConfig, SensorConfig, pressure_hpa_at

PRESET_NAMES = tuple(PRESETS)
NWARN = int(mujoco.mjtWarning.mjNWARNING)
WARNINGS = [mujoco.mjtWarning(i) for i in range(NWARN)]
G = 9.80665
SITES = ("imu", "ee", "rotor0", "rotor1", "rotor2", "rotor3")
SENSORS = ("accel", "gyro", "mag", "body_pos", "body_quat", "body_linvel", "ee_pos", "ee_quat",
           "q1", "q2", "qd1", "qd2", "tau1", "tau2")
# PX4 quad-X: (sign of x forward, sign of y left, spin); CCW rotors push the body clockwise (-z FLU).
ROTOR_LAYOUT = {
    "rotor0": (+1, -1, "ccw"),  # front-right
    "rotor1": (-1, +1, "ccw"),  # rear-left
    "rotor2": (+1, +1, "cw"),  # front-left
    "rotor3": (-1, -1, "cw"),  # rear-right
}


def warnings_of(data: mujoco.MjData) -> dict[str, int]:
    return {w.name: int(data.warning[int(w)].number) for w in WARNINGS if data.warning[int(w)].number}


def quiet_plant(preset: str, seed: int = 0) -> Plant:
    return Plant(preset, seed=seed, sensors=SensorConfig().without_noise())


# -- the model ---------------------------------------------------------------------------------


@pytest.mark.parametrize("name", PRESET_NAMES)
def test_preset_compiles_with_names_and_keyframes(name):
    m = build_model(name)
    preset = get_preset(name)
    for key in ("hover", "ground"):
        assert m.key(key).id >= 0
    for site in SITES:
        assert m.site(site).id >= 0
    for sensor in SENSORS:
        assert m.sensor(sensor).id >= 0
    assert [m.actuator(i).name for i in range(m.nu)] == [*ROTOR_ACTUATORS, *SERVO_ACTUATORS]
    for joint in ARM_JOINTS:
        assert m.joint(joint).type == mujoco.mjtJoint.mjJNT_HINGE
    np.testing.assert_allclose(m.body_inertia[m.body("pelican").id], preset.body_inertia_kg_m2, rtol=1e-12)
    np.testing.assert_allclose(m.actuator_ctrlrange[4:6], [[-2.5, 2.5]] * 2)
    assert m.na == (4 if preset.rotor_tau_s > 0 else 0)


@pytest.mark.parametrize("name", PRESET_NAMES)
def test_masses(name):
    m = build_model(name)
    assert m.body_subtreemass[m.body("pelican").id] == pytest.approx(2.11, abs=1e-12)
    expected = {"pelican": 2.0, "arm_base": 0.03, "link1": 0.045, "link2": 0.035}
    for body, mass in expected.items():
        assert m.body_mass[m.body(body).id] == pytest.approx(mass, abs=1e-12)


@pytest.mark.parametrize("name", PRESET_NAMES)
def test_ee_at_hover_keyframe(name):
    m = build_model(name)
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("hover").id)
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.site_xpos[m.site("ee").id], [0.27587, 0.0, 1.8816], atol=1e-12)
    np.testing.assert_allclose(d.site_xmat[m.site("ee").id], np.eye(3).ravel(), atol=1e-12)
    # The paper's start in NED (ARCHITECTURE.md).
    np.testing.assert_allclose(vec_world_to_ned(d.site_xpos[m.site("ee").id]), [0.27587, 0.0, -1.8816], atol=1e-12)


@pytest.mark.parametrize("name", PRESET_NAMES)
def test_rotor_layout_and_spin(name):
    m = build_model(name)
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("hover").id)
    preset = get_preset(name)
    for i, (act, (sx, sy, spin)) in enumerate(ROTOR_LAYOUT.items()):
        aid = m.actuator(act).id
        assert aid == i
        assert m.actuator_trntype[aid] == mujoco.mjtTrn.mjTRN_SITE
        site = m.actuator_trnid[aid, 0]
        assert m.site(site).name == act
        x, y, z = m.site_pos[site]
        assert np.sign(x) == sx and np.sign(y) == sy
        assert math.hypot(x, y) == pytest.approx(0.21, abs=1e-4)
        assert abs(abs(x) - abs(y)) < 1e-12  # 45 degrees
        assert z == pytest.approx(0.02)
        gear = m.actuator_gear[aid]
        np.testing.assert_array_equal(gear[:5], [0, 0, 1, 0, 0])
        assert gear[5] == pytest.approx(-preset.rotor_km_m if spin == "ccw" else preset.rotor_km_m)
        assert m.actuator_gainprm[aid, 0] == pytest.approx(preset.rotor_thrust_max_n)
        # Physics agrees: full command on this rotor alone, body frame wrench on the free joint.
        d.ctrl[:] = 0.0
        d.ctrl[aid] = 1.0
        if m.na:
            d.act[:] = d.ctrl[: m.na]
        mujoco.mj_forward(m, d)
        f = preset.rotor_thrust_max_n
        np.testing.assert_allclose(d.qfrc_actuator[:3], [0, 0, f], atol=1e-12)  # world = body at hover
        expected_torque = np.cross([x, y, z], [0, 0, f]) + [0, 0, gear[5] * f]
        np.testing.assert_allclose(d.qfrc_actuator[3:6], expected_torque, atol=1e-12)
        # a CCW rotor (seen from above) pushes the body clockwise: -z torque in FLU
        assert (d.qfrc_actuator[5] < 0) == (spin == "ccw")


def test_often_quoted_pelican_inertia_is_refused():
    """ARCHITECTURE.md: Izz = 0.0977 breaks the triangle inequality; the realistic preset's
    0.0805 = Ixx + Iyy sits exactly on it (a flat plate) and compiles."""
    spec = build_spec(get_preset("realistic"))
    spec.body("pelican").inertia = [0.0347, 0.0458, 0.0977]
    with pytest.raises(ValueError, match="(?i)inertia"):
        spec.compile()
    ixx, iyy, izz = PRESETS["realistic"].body_inertia_kg_m2
    assert ixx + iyy == pytest.approx(izz, abs=1e-15)


# -- stepping ----------------------------------------------------------------------------------


@pytest.mark.parametrize("name", PRESET_NAMES)
def test_random_commands_one_second_no_warnings(name):
    plant = Plant(name, seed=3)
    rng = np.random.default_rng(1234)
    lim = plant.servo_torque_max_nm
    for _ in range(500):
        s = plant.sample()
        plant.apply(rng.uniform(0.0, 1.0, 4), rng.uniform(-lim, lim, 2))
        plant.advance()
    assert plant.time_us == 1_000_000
    d = plant.data
    assert d.time == pytest.approx(1.0)
    assert warnings_of(d) == {}
    for arr in (d.qpos, d.qvel, d.act, d.qacc, d.sensordata):
        assert np.all(np.isfinite(arr))
    assert all(math.isfinite(v) for v in s.imu.accel_frd_m_s2 + s.imu.gyro_frd_rad_s)


@pytest.mark.parametrize("name", PRESET_NAMES)
def test_hover_trim_holds_still(name):
    plant = quiet_plant(name)
    trim = plant.hover_trim()
    m, d = plant.model, plant.data
    assert np.all((trim[:4] > 0.4) & (trim[:4] < 0.6))  # hover command about 0.5
    # The differential cancels the arm's gravity pitch moment (about 0.10 N m, CONTROL_NOTES 9).
    thrust = trim[:4] * get_preset(name).rotor_thrust_max_n
    assert thrust.sum() == pytest.approx(2.11 * G, rel=1e-12)
    qpos0 = d.qpos.copy()
    for _ in range(500):
        plant.sample()
        plant.apply(trim[:4], trim[4:])
        plant.advance()
    mujoco.mj_forward(m, d)
    assert np.abs(d.qpos[:3] - qpos0[:3]).max() < 1e-6
    dq = np.zeros(3)
    mujoco.mju_subQuat(dq, d.qpos[3:7], qpos0[3:7])
    assert np.abs(dq).max() < 1e-6
    assert np.abs(d.qpos[7:9] - qpos0[7:9]).max() < 1e-6
    assert warnings_of(d) == {}


@pytest.mark.parametrize("name", PRESET_NAMES)
def test_ground_keyframe_stays_on_the_ground(name):
    plant = quiet_plant(name)
    plant.reset("ground")
    m, d = plant.model, plant.data
    z0 = float(d.qpos[2])
    feet = {m.geom(f"leg_{c}").id for c in ("fr", "rl", "fl", "rr")}
    floor = m.geom("floor").id
    zs = []
    for _ in range(500):
        plant.sample()
        plant.apply([0.0] * 4, [0.0, 0.0])
        plant.advance()
        zs.append(float(d.qpos[2]))
    mujoco.mj_forward(m, d)
    pairs = zip(d.contact.geom1[: d.ncon].tolist(), d.contact.geom2[: d.ncon].tolist())
    touching = {g1 if g2 == floor else g2 for g1, g2 in pairs if floor in (g1, g2)}
    assert feet <= touching
    assert max(abs(z - z0) for z in zs) < 5e-3
    assert abs(d.qvel[:3]).max() < 1e-3
    assert warnings_of(d) == {}


# -- actuators ---------------------------------------------------------------------------------


def _thrust_step_response(name: str, step: float = 0.3, n_ms: int = 40) -> tuple[np.ndarray, float, float]:
    plant = quiet_plant(name)
    m, d = plant.model, plant.data
    assert m.opt.timestep == pytest.approx(1e-3)
    trim = plant.hover_trim()
    f_max = get_preset(name).rotor_thrust_max_n
    f0 = f_max * trim[0]
    cmd = trim[:4] + step
    plant.apply(cmd, trim[4:])
    mujoco.mj_forward(m, d)
    forces = [float(d.actuator_force[0])]
    for _ in range(n_ms):
        mujoco.mj_step(m, d)
        mujoco.mj_forward(m, d)  # actuator_force of the new state
        forces.append(float(d.actuator_force[0]))
    return (np.array(forces) - f0) / (f_max * step), f0, f_max


def test_realistic_rotor_lag_63_percent_at_20_ms():
    frac, _, _ = _thrust_step_response("realistic")
    assert frac[0] == pytest.approx(0.0, abs=1e-12)
    k63 = int(np.argmax(frac >= 1.0 - math.exp(-1.0)))
    assert abs(k63 - 20) <= 1, f"63% reached at {k63} ms"
    assert frac[20] == pytest.approx(1.0 - math.exp(-1.0), abs=0.02)
    assert np.all(np.diff(frac) > 0)  # first order: monotone, no overshoot
    assert frac[-1] < 1.0


def test_paper_rotor_is_immediate():
    frac, _, _ = _thrust_step_response("paper", n_ms=3)
    np.testing.assert_allclose(frac, 1.0, atol=1e-12)


# -- sensors -----------------------------------------------------------------------------------


def test_ideal_sensors_at_hover():
    plant = quiet_plant("paper")
    s = plant.sample()
    np.testing.assert_allclose(s.imu.accel_frd_m_s2, [0.0, 0.0, -G], atol=1e-9)
    np.testing.assert_allclose(s.imu.gyro_frd_rad_s, [0.0, 0.0, 0.0], atol=1e-12)
    # WMM at Zurich, gauss NED; identity attitude: FRD reading = NED field.
    mag_ned = np.array([0.2137, 0.0112, 0.4295])
    R_NB = np.eye(3)
    np.testing.assert_allclose(s.mag.mag_frd_gauss, R_NB.T @ mag_ned, atol=1e-12)
    # Barometer: ISA troposphere at 488 m home + 2 m. (ISA tables: 954.61 hPa at 500 m.)
    alt = 488.0 + 2.0
    isa = 1013.25 * (1.0 - 0.0065 * alt / 288.15) ** 5.25588
    assert s.baro.pressure_hpa == pytest.approx(isa, abs=0.01)
    assert s.baro.pressure_hpa == pytest.approx(955.75, abs=0.01)
    assert pressure_hpa_at(500.0) == pytest.approx(954.61, abs=0.01)
    assert s.baro.temperature_degc == pytest.approx(15.0 - 0.0065 * alt, abs=1e-9)
    # GPS at home when over the origin.
    cfg = plant.sensor_config
    assert s.gps.lat_deg == pytest.approx(cfg.home_lat_deg, abs=1e-12)
    assert s.gps.lon_deg == pytest.approx(cfg.home_lon_deg, abs=1e-12)
    assert (cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_m) == (47.397742, 8.545594, 488.0)
    assert s.gps.alt_msl_m == pytest.approx(alt, abs=1e-9)
    np.testing.assert_allclose(s.mocap.pos_ned_m, [0.0, 0.0, -2.0], atol=1e-12)
    np.testing.assert_allclose(s.mocap.q_wxyz, [1.0, 0.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(s.joints.q_rad, [0.0, 0.0], atol=1e-12)


def test_mag_rotates_with_attitude():
    """Yaw 90 degrees (nose east in NED): the field's east component is the body's forward one."""
    plant = quiet_plant("paper")
    d = plant.data
    # 90 deg about world +z (up) is -90 deg yaw in NED; use a NED yaw of +90: about world -z.
    d.qpos[3:7] = [math.cos(math.pi / 4), 0.0, 0.0, -math.sin(math.pi / 4)]
    s = plant.sample()
    mag_ned = np.array([0.2137, 0.0112, 0.4295])
    R_NB = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # yaw +90 deg
    np.testing.assert_allclose(s.mag.mag_frd_gauss, R_NB.T @ mag_ned, atol=1e-12)


def _run(seed: int, n: int = 60):
    plant = Plant("realistic", seed=seed)
    trim = plant.hover_trim()
    out = []
    for _ in range(n):
        out.append(plant.sample())
        plant.apply(trim[:4], trim[4:])
        plant.advance()
    return out


def test_noise_is_seeded():
    a, b, c = _run(7), _run(7), _run(8)
    assert a == b
    assert [s.imu for s in a] != [s.imu for s in c]
    assert a[0].imu.gyro_frd_rad_s != c[0].imu.gyro_frd_rad_s
    assert a[0].gps.lat_deg != c[0].gps.lat_deg


def test_gyro_noise_std():
    noise = NoiseConfig()
    plant = Plant("paper", seed=11, sensors=SensorConfig(noise=noise))
    gyro = np.array([plant.sample().imu.gyro_frd_rad_s for _ in range(2000)])
    std = gyro.std(axis=0, ddof=1)
    np.testing.assert_allclose(std, noise.gyro_noise_rad_s, rtol=0.2)


def test_sample_state_is_the_truth_in_state_fields_order():
    """`Plant.sample_state()` (the truth-state runner's per-step read) gives, in STATE_FIELDS order
    and NED/FRD, the joints, the IMU site's position, velocity, kinematic acceleration, attitude
    and body rates, checked against MuJoCo's own site kinematics while the vehicle tilts, spins,
    translates and the arm moves."""
    from sitl.frames import quat_world_flu_to_ned_frd
    from sitl.plant import STATE_FIELDS

    plant = quiet_plant("paper")
    m, d = plant.model, plant.data
    d.qpos[3:7] = np.array([0.95, 0.12, -0.2, 0.18]) / np.linalg.norm([0.95, 0.12, -0.2, 0.18])
    d.qvel[:6] = [0.3, -0.4, 0.2, 0.5, -0.7, 0.9]  # free joint: world linear, body angular
    dofs = [int(m.jnt_dofadr[m.joint(j).id]) for j in ARM_JOINTS]
    adrs = [int(m.jnt_qposadr[m.joint(j).id]) for j in ARM_JOINTS]
    d.qpos[adrs] = [0.4, -0.3]
    d.qvel[dofs] = [1.1, -0.8]
    d.ctrl[:4] = [0.7, 0.2, 0.5, 0.9]  # uneven rotors: an angular acceleration too
    x = dict(zip(STATE_FIELDS, plant.sample_state(), strict=True))
    site = m.site("imu").id
    ang_lin = np.zeros(6)
    mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, site, ang_lin, 0)
    omega_flu = np.zeros(6)
    mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, site, omega_flu, 1)
    acc = np.zeros(6)
    mujoco.mj_objectAcceleration(m, d, mujoco.mjtObj.mjOBJ_SITE, site, acc, 0)
    q_wb = np.zeros(4)
    mujoco.mju_mat2Quat(q_wb, d.site_xmat[site])
    q_nb = np.array(quat_world_flu_to_ned_frd(q_wb))
    q = np.array([x["q_w"], x["q_x"], x["q_y"], x["q_z"]])
    np.testing.assert_allclose([x["q1_rad"], x["q2_rad"], x["qdot1_rad_s"], x["qdot2_rad_s"]],
                               [0.4, -0.3, 1.1, -0.8], atol=1e-12)
    np.testing.assert_allclose([x["pos_n_m"], x["pos_e_m"], x["pos_d_m"]], vec_world_to_ned(d.site_xpos[site]),
                               atol=1e-12)
    np.testing.assert_allclose([x["vel_n_m_s"], x["vel_e_m_s"], x["vel_d_m_s"]], vec_world_to_ned(ang_lin[3:]),
                               atol=1e-12)
    # (MuJoCo's body accelerations carry gravity as a base acceleration: the kinematic one is that + g)
    np.testing.assert_allclose([x["acc_n_m_s2"], x["acc_e_m_s2"], x["acc_d_m_s2"]],
                               vec_world_to_ned(acc[3:] + m.opt.gravity), atol=1e-9)
    assert abs(x["acc_d_m_s2"]) > 0.1  # (not hovering: the check sees the acceleration)
    assert min(np.abs(q - q_nb).max(), np.abs(q + q_nb).max()) < 1e-12
    np.testing.assert_allclose([x["omega_f_rad_s"], x["omega_r_rad_s"], x["omega_d_rad_s"]],
                               vec_world_to_ned(omega_flu[:3]), atol=1e-12)
    # the Truth of the same sample carries the same numbers
    tr = plant.truth(tuple(x.values()))
    assert tr == plant.truth() and tr.q_rad == (x["q1_rad"], x["q2_rad"]) and tr.omega_frd_rad_s[2] == x["omega_d_rad_s"]
