"""The plant's fault timeline (sitl/faults.py): a scenario's [[faults]] parsed and checked, each kind
acting on the plant's samples, commands or physics at its time, and on the airborne clock."""

from __future__ import annotations

import math

import pytest

from sitl.faults import Fault, FaultTimeline
from sitl.plant import Plant
from sitl.scenario import ScenarioError, plant_scenario


def timeline(*faults: Fault) -> FaultTimeline:
    return FaultTimeline(faults)


@pytest.mark.parametrize("table, why", [
    ({"kind": "meteor"}, "kind must be one of"),
    ({"kind": "rotor_loss"}, "needs rotor"),
    ({"kind": "rotor_loss", "rotor": 0}, "rotor must be 1..4"),
    ({"kind": "rotor_degradation", "rotor": 1, "efficiency": 1.5}, "efficiency must be within 0..1"),
    ({"kind": "servo_failure", "joint": 3}, "joint must be 1 or 2"),
    ({"kind": "servo_failure", "joint": 1, "mode": "wobbly"}, "mode must be"),
    ({"kind": "mocap_delay", "delay_s": -1}, "delay_s must be within"),
    ({"kind": "gps_glitch", "offset_ned_m": [1, 2]}, "offset_ned_m must be"),
    ({"kind": "wind_gust", "force_ned_n": [0, 100, 0]}, "within +-50"),
    ({"kind": "payload_drop", "time_s": -1}, "time_s must be >= 0"),
    ({"kind": "payload_drop", "duration_s": 0}, "duration_s must be positive"),
    ({"kind": "payload_drop", "when": "later"}, "when must be"),
    ({"kind": "rotor_loss", "rotor": 1, "motor": 2}, "unknown key(s) for rotor_loss: motor"),
])
def test_bad_fault_tables_are_refused_with_the_reason(table, why):
    with pytest.raises(ScenarioError, match="faults"):
        plant_scenario({"faults": [table]}, "f.toml")
    with pytest.raises(ScenarioError, match=why.replace("(", r"\(").replace(")", r"\)").replace("+", r"\+")):
        plant_scenario({"faults": [table]}, "f.toml")


def test_a_scenario_timeline_is_read():
    sc = plant_scenario({"faults": [{"kind": "rotor_loss", "rotor": 2, "time_s": 3.0},
                                    {"kind": "wind_gust", "time_s": 1, "duration_s": 2, "force_ned_n": [0, 3, 0],
                                     "when": "airborne"}]})
    assert sc.faults == (Fault("rotor_loss", 3.0, rotor=2),
                         Fault("wind_gust", 1.0, 2.0, "airborne", force_ned_n=(0.0, 3.0, 0.0)))


def test_rotors_and_servos_fail_at_their_time_and_for_their_duration():
    tl = timeline(Fault("rotor_loss", 1.0, rotor=2), Fault("rotor_degradation", 0.0, 0.5, rotor=3, efficiency=0.6),
                  Fault("servo_failure", 2.0, joint=1))
    u, tau = (0.5, 0.5, 0.5, 0.5), (1.0, -1.0)
    assert tl.actuators(100_000, u, tau) == ((0.5, 0.5, 0.3, 0.5), tau)
    assert tl.actuators(600_000, u, tau) == (u, tau)  # the degradation is over
    assert tl.actuators(1_000_000, u, tau) == ((0.5, 0.0, 0.5, 0.5), tau)
    assert tl.actuators(2_000_000, u, tau) == ((0.5, 0.0, 0.5, 0.5), (0.0, -1.0))


def test_sensor_faults_shape_the_samples():
    plant = Plant("realistic", seed=0)
    tl = timeline(Fault("mocap_dropout", 0.1, 0.1), Fault("gps_glitch", 0.0, offset_ned_m=(20.0, 0.0, 2.0)),
                  Fault("mocap_delay", 0.3, delay_s=0.05))
    got = []
    for _ in range(250):  # 0.5 s
        tl.before_sample(plant, plant.time_us)
        s0 = plant.sample()
        got.append((s0, tl.sample(s0)))
        plant.apply(plant.hover_trim()[:4], plant.hover_trim()[4:6])
        plant.advance()
    dropped = [f.mocap for s, f in got if 100_000 <= s.time_us < 200_000 and s.mocap is not None]
    assert dropped and all(m is None for m in dropped)
    gps = [(s.gps, f.gps) for s, f in got if s.gps is not None]
    for g0, g1 in gps:
        assert (g1.lat_deg - g0.lat_deg) * math.pi / 180 * 6_371_000 == pytest.approx(20.0, rel=1e-6)
        assert g1.alt_msl_m - g0.alt_msl_m == pytest.approx(-2.0)
    late = [(s.time_us, f.mocap) for s, f in got if s.time_us >= 300_000 and s.mocap is not None]
    assert late[0][1] is None  # the first delayed sample is not there yet
    sent = {s.time_us: s.mocap for s, _ in got if s.mocap is not None}
    for t, m in late:
        if m is not None:
            assert m == sent[t - 50_000]  # 50 ms old


def test_wind_gusts_payload_drops_and_jammed_joints_act_on_the_physics():
    plant = Plant("realistic", seed=0)
    plant.set_payload_mass(0.05)
    plant.reset("hover")
    plant.set_wind_force((1.0, 0.0, 0.0))
    tl = timeline(Fault("wind_gust", 0.1, 0.2, force_ned_n=(0.0, 3.0, 0.0)), Fault("payload_drop", 0.2),
                  Fault("servo_failure", 0.1, joint=2, mode="locked"))
    mass0 = plant.total_mass_kg
    q = []
    for k in range(200):  # 0.4 s
        t = plant.time_us
        tl.before_sample(plant, t)
        if k == 75:  # 0.15 s: gust on, payload still there
            assert plant.wind_force_ned_n == (1.0, 3.0, 0.0) and plant.total_mass_kg == pytest.approx(mass0)
        s = plant.sample()
        q.append((t, s.truth.q_rad[1]))
        trim = plant.hover_trim()
        # the servos hold the arm; once jammed, the elbow's pushes with all it has (into the gearbox)
        plant.apply(*tl.actuators(t, trim[:4], (trim[4], 2.5 if t >= 100_000 else trim[5])))
        plant.advance()
    assert plant.wind_force_ned_n == (1.0, 0.0, 0.0)  # the steady wind stays when the gust is over
    assert plant.total_mass_kg == pytest.approx(mass0 - 0.05) and plant.payload_kg == 0.0
    locked = [a for t, a in q if t >= 110_000]
    assert max(locked) - min(locked) < 0.01, "the jammed joint moved"
    assert [m for _, m in tl.log] == ["fault on: wind gust [0.0, 3.0, 0.0] N for 0.2 s", "fault on: joint 2 servo locked",
                                      "fault on: payload dropped", "fault off: wind gust [0.0, 3.0, 0.0] N for 0.2 s"]


def test_airborne_faults_count_from_the_takeoff():
    plant = Plant("realistic", seed=0)
    plant.reset("ground")
    tl = timeline(Fault("rotor_loss", 0.1, when="airborne", rotor=1))
    climb = [0.62] * 4
    t_air = None
    for _ in range(1500):
        t = plant.time_us
        tl.before_sample(plant, t)
        s = plant.sample()
        u, _ = tl.actuators(t, climb, (0.0, 0.0))
        if u[0] == 0.0:
            break
        if t_air is None and s.truth.pos_ned_m[2] < -0.5:
            t_air = t
        plant.apply(u, (0.0, 0.0))
        plant.advance()
    assert u[0] == 0.0, "the fault never came"
    assert tl._airborne_us is not None and t - tl._airborne_us == pytest.approx(100_000, abs=2000)
