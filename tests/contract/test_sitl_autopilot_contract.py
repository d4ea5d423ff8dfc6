"""sitl/ and autopilot/ agree on everything they share only through MAVLink and files.

The two packages never import each other (checked statically at the end); this file imports both
and checks that the constants, the dialect, the scaling of the HIL channels, the vehicle the
autopilot's parameters describe and the plant's MJCF, and the scenario file layout agree.
"""

from __future__ import annotations

import ast
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

import autopilot.mavlink.sim_link as ap_link
import autopilot.scenario as ap_scenario
import sitl.hil as plant_link
import sitl.scenario as plant_scenario
from autopilot.control.mixer import QUAD_X_LAYOUT, effectiveness_quad_x
from autopilot.core import FlightCore
from autopilot.kinematics import (
    ArmGeometry,
    R_BE,
    arm_gravity_moment_b,
    gravity_frd,
    joint_gravity_torque,
    p_BE_B,
)
from autopilot.params import DEFS_BY_NAME, PRESETS as GAIN_PRESETS, ParamStore
from autopilot.topics import EeTarget
from mavlink_dialect import Codec, mavlink
from sitl.model.presets import ARM_JOINTS, PRESETS, ROTOR_ACTUATORS, SERVO_ACTUATORS, build_model
from sitl.plant import Plant
from sitl.sensors import SensorConfig

REPO = Path(__file__).resolve().parents[2]
SCENARIOS = sorted((REPO / "missions" / "scenarios").glob("*.toml"))
PLANT_PRESETS = tuple(PRESETS)
DEFAULTS = ParamStore("paper")


def default(name: str) -> float:
    return DEFS_BY_NAME[name].default


# -- HIL constants ---------------------------------------------------------------------------------


def test_channel_map_and_flags_agree():
    assert plant_link.ROTOR_CHANNELS == ap_link.ROTOR_CHANNELS == (0, 1, 2, 3)
    assert plant_link.JOINT_CHANNELS == ap_link.JOINT_CHANNELS == (4, 5)
    assert not set(plant_link.ROTOR_CHANNELS) & set(plant_link.JOINT_CHANNELS)
    assert plant_link.MODE_FLAG_ARMED == ap_link.MODE_FLAG_ARMED == mavlink.MAV_MODE_FLAG_SAFETY_ARMED == 128
    assert plant_link.FLAG_LOCKSTEP == ap_link.FLAG_LOCKSTEP == mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP == 1
    assert ap_link.MODE_FLAG_CUSTOM == mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def test_hil_sensor_group_masks_agree_with_each_other_and_with_px4():
    m = mavlink
    accel = m.HIL_SENSOR_UPDATED_XACC | m.HIL_SENSOR_UPDATED_YACC | m.HIL_SENSOR_UPDATED_ZACC
    gyro = m.HIL_SENSOR_UPDATED_XGYRO | m.HIL_SENSOR_UPDATED_YGYRO | m.HIL_SENSOR_UPDATED_ZGYRO
    mag = m.HIL_SENSOR_UPDATED_XMAG | m.HIL_SENSOR_UPDATED_YMAG | m.HIL_SENSOR_UPDATED_ZMAG
    baro = m.HIL_SENSOR_UPDATED_ABS_PRESSURE | m.HIL_SENSOR_UPDATED_PRESSURE_ALT | m.HIL_SENSOR_UPDATED_TEMPERATURE
    assert plant_link.FIELDS_ACCEL == ap_link.GROUP_ACCEL == accel == 0x7
    assert plant_link.FIELDS_GYRO == ap_link.GROUP_GYRO == gyro == 0x38
    assert plant_link.FIELDS_MAG == ap_link.GROUP_MAG == mag == 0x1C0
    assert plant_link.FIELDS_BARO == ap_link.GROUP_BARO == baro == 0x1A00


def _names(module) -> set[str]:
    tree = ast.parse(Path(module.__file__).read_text())
    return {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)} | {
        n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}


def _dialect_ids(names: set[str], kind: str) -> set[int]:
    """Dialect message ids a module refers to: by id constant (kind "MAVLINK_MSG_ID_", what it reads or
    requests) or by message class (kind "MAVLink_", what it builds and sends)."""
    out = set()
    for mid, cls in mavlink.mavlink_map.items():
        if mid < 45000:
            continue
        ident = f"MAVLINK_MSG_ID_{cls.msgname}" if kind == "MAVLINK_MSG_ID_" else f"MAVLink_{cls.msgname.lower()}_message"
        if ident in names:
            out.add(mid)
    return out


def test_dialect_messages_used_on_both_sides():
    assert mavlink.MAVLINK_MSG_ID_ARM_JOINT_STATE == 45000
    assert mavlink.MAVLINK_MSG_ID_SIM_GROUND_TRUTH == 45003
    assert all(45000 <= mid <= 45099 for mid in mavlink.mavlink_map if mid >= 45000)
    plant_names, ap_names = _names(plant_link), _names(ap_link)
    # What the plant sends, from its bytes: every stream on, ground truth requested.
    p = Plant("paper", seed=0)
    link = plant_link.PlantLink(p.servo_torque_max_nm, p.step_us)
    link.intervals_us[mavlink.MAVLINK_MSG_ID_SIM_GROUND_TRUTH] = 1
    rx = Codec(255, 0)
    sent = set()
    for _ in range(50):
        sent |= {m.get_msgId() for m in rx.parse(link.sample_bytes(p.sample()))}
        p.advance()
    sent_by_plant = {mid for mid in sent if mid >= 45000}
    handled_by_ap = _dialect_ids(ap_names, "MAVLINK_MSG_ID_")
    assert sent_by_plant == {45000, 45003}
    assert sent_by_plant <= handled_by_ap, "the plant sends dialect messages the autopilot never reads"
    # What the autopilot asks for (SET_MESSAGE_INTERVAL), the plant honours.
    assert _dialect_ids(plant_names, "MAVLINK_MSG_ID_") >= {45003}


def test_ground_truth_requests_are_accepted_by_the_plant():
    core = FlightCore(ParamStore("paper"), "truth")
    link = ap_link.SimLink(core)
    plant = plant_link.PlantLink(servo_torque_max_nm=2.5, step_us=2000)
    assert plant.receive(link.connected()) == []
    acks = Codec(255, 0).parse(plant.take_outbox())
    assert [(a.command, a.result) for a in acks] == [(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                                                      mavlink.MAV_RESULT_ACCEPTED)] * 4
    assert plant.intervals_us[mavlink.MAVLINK_MSG_ID_SIM_GROUND_TRUTH] > 0
    # the truth carries joints and pose: the encoder and motion-capture streams are turned off
    assert plant.sensor_streams_off == {mavlink.MAVLINK_MSG_ID_ARM_JOINT_STATE, mavlink.MAVLINK_MSG_ID_ODOMETRY}
    assert mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION in plant.intervals_us
    assert plant.stats.heartbeats == 1


@pytest.mark.parametrize("state", ["truth", "estimated"])
def test_one_hil_round_trip_carries_the_core_outputs_to_the_plant(state):
    """PlantLink -> SimLink -> FlightCore -> SimLink -> PlantLink: the plant gets the core's rotor
    commands and joint torques (float32 on the wire), torques scaled by the shared servo limit."""
    p = Plant("paper", seed=0)
    plant = plant_link.PlantLink(p.servo_torque_max_nm, p.step_us)
    core = FlightCore(ParamStore("paper", {"JNT_KP1": 400.0}), state)
    core.arm()
    core.set_ee_target(EeTarget((0.35, 0.0, -1.9)))
    outputs = []
    link = ap_link.SimLink(core, on_step=lambda t, out: outputs.append(out))
    plant.receive(link.connected())
    plant.take_outbox()
    cmds = []
    for _ in range(20):
        s = p.sample()
        cmds += plant.receive(link.receive(plant.sample_bytes(s)))
        p.apply(cmds[-1].rotor_cmd, cmds[-1].joint_tau_nm)
        p.advance()
    assert len(cmds) == len(outputs) == 20
    for cmd, out in zip(cmds, outputs):
        assert cmd.time_usec == out.time_us and cmd.armed and cmd.lockstep
        assert np.allclose(cmd.rotor_cmd, out.rotor_cmd, atol=1e-6)
        assert np.allclose(cmd.joint_tau_nm, out.joint_tau_nm, atol=1e-5)
    assert any(abs(t) > 0.01 for c in cmds for t in c.joint_tau_nm), "the joint channels were exercised"


def test_joint_channel_scaling_saturates_at_the_servo_limit():
    lim = default("AM_TAU_MAX_NM")
    msg = mavlink.MAVLink_hil_actuator_controls_message(1, [0.5] * 4 + [0.4, -1.7] + [0.0] * 10, 129, 1)
    cmd = plant_link.decode_actuators(msg, lim)
    assert cmd.joint_tau_nm == pytest.approx((0.4 * lim, -lim))
    assert cmd.rotor_cmd == pytest.approx((0.5,) * 4)
    off = plant_link.decode_actuators(mavlink.MAVLink_hil_actuator_controls_message(1, [1.0] * 16, 1, 1), lim)
    assert off.rotor_cmd == (0.0,) * 4 and not off.armed
    assert off.joint_tau_nm == pytest.approx((lim, lim)), "disarmed, the servos are still powered"


# -- the vehicle: parameters vs MJCF ---------------------------------------------------------------


@pytest.mark.parametrize("preset", PLANT_PRESETS)
def test_servo_limit_is_the_autopilot_torque_scale(preset):
    plant = Plant(preset, sensors=SensorConfig().without_noise())
    assert PRESETS[preset].servo_torque_max_nm == plant.servo_torque_max_nm == default("AM_TAU_MAX_NM")
    m = plant.model
    for name in SERVO_ACTUATORS:
        assert m.actuator_ctrlrange[m.actuator(name).id].tolist() == [-plant.servo_torque_max_nm,
                                                                     plant.servo_torque_max_nm]
    for gains in GAIN_PRESETS:
        assert ParamStore(gains)["AM_TAU_MAX_NM"] == plant.servo_torque_max_nm


@pytest.mark.parametrize("preset", PLANT_PRESETS)
def test_vehicle_mass_is_the_plant_total_mass(preset):
    plant = Plant(preset, sensors=SensorConfig().without_noise())
    assert plant.total_mass_kg == pytest.approx(default("VEH_MASS_KG"), abs=1e-9)
    for gains in GAIN_PRESETS:
        assert ParamStore(gains)["VEH_MASS_KG"] == default("VEH_MASS_KG")


@pytest.mark.parametrize("preset", PLANT_PRESETS)
def test_rotor_thrust_arm_and_drag_match_the_mjcf(preset):
    m = build_model(preset)
    tmax, arm, km = default("CA_ROT_TMAX_N"), default("CA_ROT_ARM_M"), default("CA_ROT_KM")
    assert PRESETS[preset].rotor_thrust_max_n == tmax and PRESETS[preset].rotor_km_m == km
    for i, name in enumerate(ROTOR_ACTUATORS):
        aid = m.actuator(name).id
        assert aid == plant_link.ROTOR_CHANNELS[i]
        assert m.actuator_gainprm[aid, 0] == pytest.approx(tmax)
        assert m.actuator_ctrlrange[aid].tolist() == [0.0, 1.0]
        gear = m.actuator_gear[aid]
        assert gear[:3].tolist() == [0.0, 0.0, 1.0] and gear[3:5].tolist() == [0.0, 0.0]
        assert abs(gear[5]) == pytest.approx(km)
        site = m.site_pos[m.actuator_trnid[aid, 0]]
        assert math.hypot(site[0], site[1]) == pytest.approx(arm, abs=1e-4)
        sx, sy, spin = QUAD_X_LAYOUT[i]  # FRD signs; spin +1 = CCW
        assert (np.sign(site[0]), -np.sign(site[1])) == (sx, sy), f"{name} sits elsewhere than the mixer thinks"
        assert -np.sign(gear[5]) == spin, f"{name} spins the other way (FLU: a CCW rotor gives -z torque)"


@pytest.mark.parametrize("preset", PLANT_PRESETS)
def test_mixer_effectiveness_is_the_mjcf_wrench(preset):
    """Column j of the autopilot's B times the max thrust = the wrench of rotor j at command 1
    in the plant, in FRD (thrust up positive, torques about B)."""
    m = build_model(preset)
    B = effectiveness_quad_x(default("CA_ROT_ARM_M"), default("CA_ROT_KM")) * default("CA_ROT_TMAX_N")
    for j, name in enumerate(ROTOR_ACTUATORS):
        aid = m.actuator(name).id
        gain = m.actuator_gainprm[aid, 0]
        gear = m.actuator_gear[aid]
        r = m.site_pos[m.actuator_trnid[aid, 0]]
        f = np.array([0.0, 0.0, gear[2] * gain])  # site frames are aligned with the body
        t_flu = np.cross(r, f) + np.array([0.0, 0.0, gear[5] * gain])
        wrench_frd = [f[2], t_flu[0], -t_flu[1], -t_flu[2]]
        assert np.allclose(B[:, j], wrench_frd, atol=2e-3 * gain), f"{name}: {B[:, j]} vs {wrench_frd}"


def _arm_model():
    m = build_model("paper")
    return m, mujoco.MjData(m)


def test_arm_geometry_matches_the_mjcf_bodies():
    m, _ = _arm_model()
    g = ArmGeometry.from_params(DEFAULTS)
    link1, link2, base = m.body("link1"), m.body("link2"), m.body("arm_base")
    assert m.body_pos[base.id].tolist() == [0.0, 0.0, 0.0]
    assert m.body_pos[link1.id].tolist() == pytest.approx([0.0, 0.0, -g.base_z_m])
    assert m.body_pos[link2.id].tolist() == pytest.approx([g.l1_m, 0.0, 0.0])
    assert m.site_pos[m.site("ee").id].tolist() == pytest.approx([g.l2_m, 0.0, 0.0])
    assert m.body_mass[link1.id] == pytest.approx(g.l1_kg)
    assert m.body_mass[link2.id] == pytest.approx(g.l2_kg)
    assert m.body_ipos[link1.id].tolist() == pytest.approx([g.l1_com_m, 0.0, 0.0])
    assert m.body_ipos[link2.id].tolist() == pytest.approx([g.l2_com_m, 0.0, 0.0])
    lo, hi = DEFAULTS["AM_Q_MIN_RAD"], DEFAULTS["AM_Q_MAX_RAD"]
    for j in ARM_JOINTS:
        assert m.jnt_range[m.joint(j).id].tolist() == pytest.approx([lo, hi])
        assert m.jnt_axis[m.joint(j).id].tolist() == [0.0, 1.0, 0.0]  # +y FLU = -y FRD (kinematics.rot_arm)


QS = [(0.0, 0.0), (0.7, -0.4), (-1.2, 1.5), (1.9, -1.9), (-0.3, -0.8)]


def _pose_arm(m, d, q):
    d.qpos[:] = 0.0
    d.qpos[3] = 1.0
    d.qpos[2] = 2.0
    for j, v in zip(ARM_JOINTS, q):
        d.qpos[m.jnt_qposadr[m.joint(j).id]] = v
    d.qvel[:] = 0.0
    mujoco.mj_forward(m, d)


FLIP = np.diag([1.0, -1.0, -1.0])  # FLU <-> FRD


@pytest.mark.parametrize("q", QS)
def test_arm_kinematics_match_the_mjcf(q):
    m, d = _arm_model()
    g = ArmGeometry.from_params(DEFAULTS)
    _pose_arm(m, d, q)
    body = m.body("pelican").id
    ee = m.site("ee").id
    p_flu = d.site_xpos[ee] - d.xpos[body]  # body at identity attitude: world axes = FLU
    assert np.allclose(FLIP @ p_flu, p_BE_B(q, g), atol=1e-9)
    R_flu = d.site_xmat[ee].reshape(3, 3)
    assert np.allclose(FLIP @ R_flu @ FLIP, R_BE(q), atol=1e-9)


@pytest.mark.parametrize("q", QS)
def test_arm_gravity_models_match_the_mjcf(q):
    m, d = _arm_model()
    g = ArmGeometry.from_params(DEFAULTS)
    _pose_arm(m, d, q)
    gb = gravity_frd((1.0, 0.0, 0.0, 0.0), 9.80665)
    dofs = [int(m.jnt_dofadr[m.joint(j).id]) for j in ARM_JOINTS]
    # qfrc_bias is the force that cancels gravity: the gravity torque is its negative.
    assert np.allclose(joint_gravity_torque(gb, q, g), -d.qfrc_bias[dofs], atol=1e-9)
    body = m.body("pelican").id
    com = d.subtree_com[body] - d.xpos[body]
    weight = np.array([0.0, 0.0, -9.80665])  # per kg, world = FLU here
    arm_mass = sum(m.body_mass[m.body(n).id] for n in ("link1", "link2"))
    # Moment of the links' weight about B (the base rod hangs on the axis: no moment when level).
    moment_flu = np.zeros(3)
    for n in ("link1", "link2"):
        bid = m.body(n).id
        moment_flu += np.cross(d.xipos[bid] - d.xpos[body], m.body_mass[bid] * weight)
    assert np.allclose(arm_gravity_moment_b(gb, q, g), FLIP @ moment_flu, atol=1e-9)
    # And the same as the plant's whole-subtree moment, which its hover trim cancels.
    total = np.cross(com, m.body_subtreemass[body] * weight)
    assert np.allclose(FLIP @ total, arm_gravity_moment_b(gb, q, g), atol=1e-9)
    assert arm_mass == pytest.approx(g.l1_kg + g.l2_kg)


# -- scenario files --------------------------------------------------------------------------------


def test_scenario_top_level_tables_agree():
    assert plant_scenario.TOP_LEVEL == ap_scenario.TOP_LEVEL


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_both_loaders_accept_every_bundled_scenario(path):
    assert plant_scenario.load_plant_scenario(path).preset in PRESETS
    assert ap_scenario.load_autopilot_scenario(path).gains in GAIN_PRESETS


def test_there_are_bundled_scenarios():
    assert {"paper", "tuned_estimated"} <= {p.stem for p in SCENARIOS}


def test_both_loaders_reject_an_unknown_top_level_table(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(SCENARIOS[0].read_text() + "\n[weather]\nrain = true\n")
    with pytest.raises(plant_scenario.ScenarioError, match="weather"):
        plant_scenario.load_plant_scenario(bad)
    with pytest.raises(ap_scenario.ScenarioError, match="weather"):
        ap_scenario.load_autopilot_scenario(bad)


# -- no imports across ------------------------------------------------------------------------------


def _imported_top_levels(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) in (
                "import_module", "__import__") and node.args and isinstance(node.args[0], ast.Constant):
            out.add(str(node.args[0].value).split(".")[0])
    return out


@pytest.mark.parametrize("pkg, other", [("sitl", "autopilot"), ("autopilot", "sitl")])
def test_sitl_and_autopilot_never_import_each_other(pkg, other):
    files = sorted((REPO / pkg).rglob("*.py"))
    assert len(files) > 5
    offenders = [str(f.relative_to(REPO)) for f in files if other in _imported_top_levels(f)]
    assert not offenders, f"{pkg} imports {other}: {offenders}"
