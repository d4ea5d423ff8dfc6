"""The companion's stack (companion.onboard.Companion) against a PX4-like flight controller and a
ground station, in fake time: what crosses the flight-controller link, PX4's offboard rules, the
end-effector services of component 191."""

from __future__ import annotations


import pytest
from fake_fc import OFFBOARD, FakeFc
from mavlink_dialect import Codec, mavlink as M

from autopilot.params import ParamStore
from gcs.protocol import statustext_of
from companion.offboard import TYPE_MASK_ACC_IGNORED
from companion.onboard import COMMON_IDS, Companion

STEP_US = 2000
GCS = (255, 190)


class Rig:
    def __init__(self, refuse_offboard: int = 0):
        self.c = Companion(ParamStore("tuned"), 1)
        self.fc = FakeFc(refuse_offboard=refuse_offboard)
        self.gcs = Codec(*GCS)
        self.gcs_rx = Codec(255, 0)
        self.to_gcs: list = []
        self.now = 10_000_000
        self.q = (0.0, 0.0)

    def ground(self, msg) -> None:
        self.c.receive("gcs", self.gcs.pack(msg), self.now)

    def run(self, seconds: float) -> None:
        end = self.now + int(seconds * 1e6)
        next_hb = 0
        while self.now < end:
            self.now += STEP_US
            if self.now >= next_hb:
                next_hb = self.now + 1_000_000
                self.ground(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
            data = self.fc.poll(self.now)
            if data:
                self.c.receive("fc", data, self.now)
            ref = self.c.bus.reference
            if ref is not None:
                self.q = ref.q_rad  # perfect servos
            self.c.servo_cycle(self.now, self.q, (0.0, 0.0))
            out = self.c.poll(self.now)
            if "fc" in out:
                reply = self.fc.handle(out["fc"], self.now)
                if reply:
                    self.c.receive("fc", reply, self.now)
            if "gcs" in out:
                self.to_gcs += self.gcs_rx.parse(out["gcs"], final=True)

    def of(self, msgs, name):
        return [m for m in msgs if m.get_type() == name]


def ee_goto(n, e, d, pitch=0.0, yaw=0.0):
    return M.MAVLink_command_long_message(1, 191, M.MAV_CMD_NAV_END_EFFECTOR_WAYPOINT, 0, 0, 0, pitch, yaw, n, e, d)


@pytest.fixture
def rig():
    r = Rig()
    r.run(1.0)
    return r


def test_only_common_messages_reach_the_flight_controller_and_streams_are_requested(rig):
    r = rig
    r.ground(ee_goto(0.4, 0.1, -1.9))
    target = M.MAVLink_set_end_effector_position_target_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0, 0.3, 0, -1.9, 0, 0,
                                                                0, 0)
    r.ground(target)  # dialect, addressed to the autopilot: not for a stock PX4
    r.run(3.0)
    fc = r.fc
    assert fc.received, "nothing reached the flight controller"
    assert fc.unknown == 0, "a message outside common.xml crossed the flight-controller link"
    assert all(m.get_msgId() in COMMON_IDS for m in fc.received)
    asked = {int(m.param1): m.param2 for m in fc.commands if m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL}
    assert asked[M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION] == 20_000 and asked[M.MAVLINK_MSG_ID_LOCAL_POSITION_NED] == 20_000
    assert any(m.get_type() == "TIMESYNC" and m.tc1 == 0 for m in fc.received)
    assert r.c.router.filtered_ids.get(M.MAVLINK_MSG_ID_END_EFFECTOR_STATE, 0) > 0
    # ... while the ground stations get the dialect's end-effector state from component 191.
    ee = r.of(r.to_gcs, "END_EFFECTOR_STATE")
    assert ee and all(m.get_srcComponent() == 191 for m in ee)
    hb = [m for m in r.of(r.to_gcs, "HEARTBEAT") if m.get_srcComponent() == 191]
    assert hb and hb[-1].type == M.MAV_TYPE_ONBOARD_CONTROLLER and hb[-1].autopilot == M.MAV_AUTOPILOT_INVALID


def test_offboard_streams_first_then_switches_with_px4s_custom_mode_and_flies_the_ee(rig):
    r = rig
    r.ground(ee_goto(0.276, 0.2, -2.0 + 0.1184 + 0.0))
    t0 = r.now
    r.run(0.3)
    acks = [m for m in r.of(r.to_gcs, "COMMAND_ACK") if m.command == M.MAV_CMD_NAV_END_EFFECTOR_WAYPOINT]
    assert acks and acks[0].result == M.MAV_RESULT_ACCEPTED and acks[0].get_srcComponent() == 191
    assert r.fc.setpoints, "setpoints stream before the switch"
    assert not [m for m in r.fc.commands if m.command == M.MAV_CMD_DO_SET_MODE], "no switch before PRIME_US"
    r.run(3.0)
    modes = [m for m in r.fc.commands if m.command == M.MAV_CMD_DO_SET_MODE]
    assert len(modes) == 1 and (modes[0].param1, modes[0].param2) == (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6)
    assert r.fc.mode == OFFBOARD
    t_sp = sorted(sp.time_boot_ms for sp in r.fc.setpoints)
    assert max(b - a for a, b in zip(t_sp, t_sp[1:])) <= 500, "the stream never drops below 2 Hz"
    assert len(t_sp) / ((r.now - t0) * 1e-6) == pytest.approx(50, rel=0.1)
    sp = r.fc.setpoints[-1]
    # Position and velocity feed-forward, the acceleration ignored (CLIK gives none; see companion.onboard)
    assert sp.type_mask == TYPE_MASK_ACC_IGNORED and sp.coordinate_frame == M.MAV_FRAME_LOCAL_NED
    assert sp.target_component == 1 and (sp.afx, sp.afy, sp.afz) == (0.0, 0.0, 0.0)
    # The end-effector goes 0.2 m east: the arm is planar in x-z, so the body goes east.
    assert sp.y == pytest.approx(0.2, abs=0.02)


def test_a_refused_switch_is_retried_and_the_pilot_taking_over_ends_the_task():
    r = Rig(refuse_offboard=1)
    r.run(1.0)
    r.ground(ee_goto(0.276, 0.1, -1.88))
    r.run(3.0)
    modes = [m for m in r.fc.commands if m.command == M.MAV_CMD_DO_SET_MODE]
    assert len(modes) == 2 and r.fc.mode == OFFBOARD
    r.fc.mode = (3, 0)  # POSCTL: the pilot took over
    n = len(r.fc.setpoints)
    r.run(2.5)
    assert len([m for m in r.fc.commands if m.command == M.MAV_CMD_DO_SET_MODE]) == 2, "never switches back itself"
    assert len(r.fc.setpoints) - n <= 60, "the stream stops once the flight controller left OFFBOARD"
    assert any("FC left OFFBOARD" in statustext_of(m) for m in r.of(r.to_gcs, "STATUSTEXT"))


def test_ee_targets_the_companion_cannot_fly_are_refused_with_a_reason(rig):
    r = rig
    r.ground(ee_goto(0.3, 0.0, -1.9, pitch=120.0))
    r.ground(ee_goto(0.3, 0.0, 0.5))  # below the ground
    r.ground(M.MAVLink_command_long_message(1, 191, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    r.run(0.1)
    acks = r.of(r.to_gcs, "COMMAND_ACK")
    assert [a.result for a in acks] == [M.MAV_RESULT_DENIED, M.MAV_RESULT_DENIED, M.MAV_RESULT_UNSUPPORTED]
    texts = [statustext_of(m) for m in r.of(r.to_gcs, "STATUSTEXT")]
    assert any("pitch" in t for t in texts) and any("altitude" in t or "below" in t for t in texts)
    assert not r.fc.setpoints


def test_the_ground_reads_and_sets_the_companions_parameters(rig):
    r = rig
    r.ground(M.MAVLink_param_request_list_message(1, 191))
    r.run(0.5)
    names = {bytes(m.param_id).rstrip(b"\0").decode() if isinstance(m.param_id, (bytes, bytearray)) else m.param_id
             for m in r.of(r.to_gcs, "PARAM_VALUE") if m.get_srcComponent() == 191}
    assert {"CLIK_K_POS", "JNT_KP1", "AM_L1_M", "SCH_JNT_HZ"} <= names and "POS_X_P" not in names
    r.ground(M.MAVLink_param_set_message(1, 191, b"CLIK_K_POS", 2.0, M.MAV_PARAM_TYPE_REAL32))
    r.run(0.1)
    assert r.c.reference.clik.K[0] == 2.0
