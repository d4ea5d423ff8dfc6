"""Bad input never crashes the autopilot and never flies it: each case gets its proper reply (or, where PX4
stays silent, none) and leaves the vehicle as it was (still landed and disarmed, still holding, still in
OFFBOARD at its setpoint).

Every case adds a row (what was tried | the replies seen | the vehicle afterwards) to the session's
`bad_input_table`; `GROUND_BAD_INPUT_TABLE=docs/bad_input.md pytest tests/autopilot/ground` writes it,
which is where docs/bad_input.md's table comes from.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from typing import Callable

import pytest

from mavlink_dialect import mavlink as M

NAN = math.nan
INF = math.inf
ARM = M.MAV_CMD_COMPONENT_ARM_DISARM
EE_WAYPOINT = M.MAV_CMD_NAV_END_EFFECTOR_WAYPOINT
LOCAL_NED = M.MAV_FRAME_LOCAL_NED
REL_ALT_INT = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
R = M  # enums

# The geofence is off by default (PX4's GF_MAX_* = 0); the fence cases set it.
FENCE = {"params": {"GF_MAX_HOR_DIST": 50.0, "GF_MAX_VER_DIST": 20.0}}

TELEMETRY = {"HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED",
             "ATTITUDE", "ATTITUDE_QUATERNION", "GPS_RAW_INT", "BATTERY_STATUS", "HOME_POSITION", "ALTITUDE",
             "VFR_HUD", "ESTIMATOR_STATUS", "SYSTEM_TIME", "MISSION_CURRENT", "END_EFFECTOR_STATE",
             "ARM_JOINT_STATE", "HIGHRES_IMU", "ODOMETRY", "ATTITUDE_TARGET", "POSITION_TARGET_LOCAL_NED",
             "POSITION_TARGET_GLOBAL_INT", "SCALED_PRESSURE", "SERVO_OUTPUT_RAW", "GPS_GLOBAL_ORIGIN", "TIMESYNC"}


# -- what a case does and expects ------------------------------------------------------------------

@dataclass
class Case:
    id: str
    tried: str
    start: str  # "ground" (landed, disarmed), "flying" (hovering in LOITER), "offboard" (OFFBOARD at a setpoint)
    act: Callable
    expect: Callable  # expect(sim, mark) -> None, asserts on the replies
    observe_s: float = 1.0
    unchanged: bool = True
    note: str = ""
    extra: dict = field(default_factory=dict)


def replies(sim, mark):
    """What came back after `mark` except the streams (the vehicle's own PING requests included)."""
    return [m for m in sim.replies(None, mark) if m.get_type() not in TELEMETRY
            and not (m.get_type() == "PING" and m.target_system == 0)]


def ack_is(cmd, result):
    def check(sim, mark):
        acks = [m for m in sim.replies("COMMAND_ACK", mark) if m.command == cmd]
        assert len(acks) == 1, acks
        assert acks[0].result == result, (acks[0].result, result)
        assert (acks[0].target_system, acks[0].target_component) == (245, 190)
    return check


def text_has(*parts):
    def check(sim, mark):
        texts = sim.texts(mark)
        assert any(all(p in t for p in parts) for t in texts), texts
    return check


def both(*checks):
    def check(sim, mark):
        for c in checks:
            c(sim, mark)
    return check


def nothing(sim, mark):
    assert replies(sim, mark) == [], [m.get_type() for m in replies(sim, mark)]


def no_ack(sim, mark):
    assert not sim.replies("COMMAND_ACK", mark)


def mission_ack_is(result):
    def check(sim, mark):
        acks = sim.replies("MISSION_ACK", mark)
        assert acks and acks[-1].type == result, [a.type for a in acks]
    return check


def param_error_is(code):
    def check(sim, mark):
        errs = sim.replies("PARAM_ERROR", mark)
        assert errs and errs[0].error == code, errs
    return check


def cmd(command, *params, target=(1, 1)):
    def act(sim):
        sim.send(sim.command_long(command, *params, target=target))
    return act


def cmd_int(command, frame, p1=NAN, p2=NAN, p3=NAN, p4=NAN, x=0, y=0, z=NAN, where=None):
    def act(sim):
        xx, yy, zz = x, y, z
        if where is not None:  # (n, e, height above home) -> lat/lon e7, AMSL
            n, e, h = where(sim)
            lat, lon, alt = sim.commander.origin.to_global(n, e, sim.home[2] - h)
            xx, yy, zz = int(round(lat * 1e7)), int(round(lon * 1e7)), alt
        sim.send(sim.command_int_msg(command, frame, p1, p2, p3, p4, xx, yy, zz))
    return act


def raw(make_bytes):
    def act(sim):
        sim.send_raw(make_bytes(sim))
    return act


def message(build):
    def act(sim):
        sim.send(build(sim))
    return act


def upload(items_of, count=None):
    def act(sim):
        sim.upload(items_of(sim), count=count)
    return act


def param_set(name, value, ptype=M.MAV_PARAM_TYPE_REAL32):
    def act(sim):
        sim.send(M.MAVLink_param_set_message(1, 1, name.encode(), value, ptype))
    return act


def ee_item(sim, seq, n, e, d, pitch=0.0):
    return sim.item(seq, LOCAL_NED, EE_WAYPOINT, 0.0, 0.0, pitch, 0.0, round(n * 1e4), round(e * 1e4), d)


def with_bad_ee(make):
    def items(sim):
        return [sim.item(0, REL_ALT_INT, M.MAV_CMD_NAV_TAKEOFF, z=2.0, current=1), make(sim),
                sim.item(2, REL_ALT_INT, M.MAV_CMD_NAV_LAND)]
    return items


def pos_sp(x, y, z, mask=2552, frame=LOCAL_NED, vx=0.0, vy=0.0, vz=0.0):
    return M.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, x, y, z, vx, vy, vz,
                                                           0.0, 0.0, 0.0, 0.0, 0.0)


def ee_sp(x, y, z, yaw=0.0, pitch=0.0):
    return M.MAVLink_set_end_effector_position_target_message(0, 1, 1, LOCAL_NED, 0, x, y, z, 0, 0, yaw, pitch)


def att_sp(q, thrust, mask=7, rates=(0.0, 0.0, 0.0)):
    return M.MAVLink_set_attitude_target_message(0, 1, 1, mask, q, *rates, thrust)


def garbage(n, seed=1):
    rng = random.Random(seed)
    return bytes(rng.randrange(256) for _ in range(n))


def bad_crc(sim):
    frame = bytearray(sim.pack(sim.command_long(ARM, 1)))
    frame[-1] ^= 0xFF
    return bytes(frame)


def garbage_then_valid(sim):
    return garbage(300, 7) + b"\xfd" * 40 + bad_crc(sim) + sim.pack(sim.command_long(M.MAV_CMD_REQUEST_MESSAGE, 148))


def heartbeat_rate_after(sim):
    t0 = sim.now_us
    sim.fly(2.0)
    return sim.rate_hz("HEARTBEAT", "api", t0, sim.now_us)


def ee_here(sim, dn=0.0, de=0.0, dd=0.0):
    p = sim.ee()
    return (p[0] + dn, p[1] + de, p[2] + dd)


# -- the cases ----------------------------------------------------------------------------------------

GROUND = [
    Case("garbage", "4000 random bytes (seeded)", "ground", raw(lambda s: garbage(4000)), nothing),
    Case("bad-crc", "a COMMAND_LONG arm frame with a corrupted CRC byte", "ground", raw(bad_crc), nothing),
    Case("truncated", "the first 10 bytes of a COMMAND_LONG arm frame", "ground",
         raw(lambda s: s.pack(s.command_long(ARM, 1))[:10]), nothing),
    Case("garbage-then-valid", "garbage, 40 stray 0xFD, a bad-CRC frame and then a valid REQUEST_MESSAGE(148), "
         "in one datagram", "ground", raw(garbage_then_valid),
         both(ack_is(M.MAV_CMD_REQUEST_MESSAGE, R.MAV_RESULT_ACCEPTED),
              lambda s, m: s.replies("AUTOPILOT_VERSION", m) or pytest.fail("no AUTOPILOT_VERSION"))),
    Case("arm-all-nan", "CRC-valid COMMAND_LONG 400 (arm) with all seven params NaN", "ground",
         cmd(ARM, *[NAN] * 7), ack_is(ARM, R.MAV_RESULT_UNSUPPORTED)),
    Case("arm-half", "arm with param1 = 0.5", "ground", cmd(ARM, 0.5), ack_is(ARM, R.MAV_RESULT_UNSUPPORTED)),
    Case("set-mode-nan", "DO_SET_MODE with all params NaN", "ground", cmd(M.MAV_CMD_DO_SET_MODE, *[NAN] * 7),
         ack_is(M.MAV_CMD_DO_SET_MODE, R.MAV_RESULT_DENIED)),
    Case("auto-ready", "DO_SET_MODE [1, 4, 1] (AUTO READY, not a PX4 target mode)", "ground",
         cmd(M.MAV_CMD_DO_SET_MODE, 1, 4, 1), ack_is(M.MAV_CMD_DO_SET_MODE, R.MAV_RESULT_TEMPORARILY_REJECTED)),
    Case("manual-mode", "DO_SET_MODE [1, 1, 0] (MANUAL) without manual control input", "ground",
         cmd(M.MAV_CMD_DO_SET_MODE, 1, 1, 0),
         both(ack_is(M.MAV_CMD_DO_SET_MODE, R.MAV_RESULT_TEMPORARILY_REJECTED), text_has("no manual control"))),
    Case("takeoff-disarmed", "NAV_TAKEOFF (all NaN) while disarmed", "ground", cmd(M.MAV_CMD_NAV_TAKEOFF),
         both(ack_is(M.MAV_CMD_NAV_TAKEOFF, R.MAV_RESULT_TEMPORARILY_REJECTED), text_has("Takeoff denied"))),
    Case("ee-on-ground", "45080 EE waypoint 1 m up while landed and disarmed", "ground",
         lambda s: s.send(s.command_long(EE_WAYPOINT, 0, 0, 0, 0, *ee_here(s, dd=-1.0))),
         both(ack_is(EE_WAYPOINT, R.MAV_RESULT_TEMPORARILY_REJECTED), text_has("not flying"))),
    Case("reposition-on-ground", "DO_REPOSITION (COMMAND_INT, param2 = 1) while landed", "ground",
         cmd_int(M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_INT, NAN, 1, where=lambda s: (1.0, 0.0, 2.0)),
         ack_is(M.MAV_CMD_DO_REPOSITION, R.MAV_RESULT_TEMPORARILY_REJECTED)),
    Case("offboard-no-setpoint", "DO_SET_MODE [1, 6, 0] (OFFBOARD) with no setpoint ever sent", "ground",
         cmd(M.MAV_CMD_DO_SET_MODE, 1, 6, 0),
         both(ack_is(M.MAV_CMD_DO_SET_MODE, R.MAV_RESULT_TEMPORARILY_REJECTED), text_has("OFFBOARD"))),
    Case("other-system", "COMMAND_LONG arm addressed to system 2", "ground", cmd(ARM, 1, target=(2, 1)), nothing),
    Case("other-component", "COMMAND_LONG arm addressed to component 50 of system 1", "ground",
         cmd(ARM, 1, target=(1, 50)), nothing),
    Case("mission-count-huge", "MISSION_COUNT 65535", "ground",
         message(lambda s: M.MAVLink_mission_count_message(1, 1, 65535, 0)),
         both(mission_ack_is(R.MAV_MISSION_NO_SPACE), text_has("65535"))),
    Case("mission-out-of-order", "MISSION_COUNT 3, then item 1 where item 0 was requested, then silence",
         "ground", lambda s: (s.send(M.MAVLink_mission_count_message(1, 1, 3, 0)), s.fly(0.02),
                              s.send(s.item(1, REL_ALT_INT, M.MAV_CMD_NAV_LAND))),
         both(lambda s, m: [r.seq for r in s.replies("MISSION_REQUEST_INT", m)] == [0] * 6
              or pytest.fail(str([r.seq for r in s.replies("MISSION_REQUEST_INT", m)])),
              text_has("Operation timeout"), lambda s, m: not s.replies("MISSION_ACK", m) or pytest.fail("ACK")),
         observe_s=3.6),
    Case("mission-item-no-transfer", "a MISSION_ITEM_INT with no upload in progress", "ground",
         message(lambda s: s.item(0, REL_ALT_INT, M.MAV_CMD_NAV_TAKEOFF, z=2.0, current=1)),
         mission_ack_is(R.MAV_MISSION_ERROR)),
    Case("mission-ee-floor", "mission EE waypoint below EE_MIN_ALT (2 cm above home level)", "ground",
         upload(with_bad_ee(lambda s: ee_item(s, 1, 0.45, 0.1, s.home[2] - 0.02))),
         mission_ack_is(R.MAV_MISSION_INVALID_PARAM7)),
    Case("mission-ee-fence", "mission EE waypoint 55 m from home (GF_MAX_HOR_DIST 50 m)", "ground",
         upload(with_bad_ee(lambda s: ee_item(s, 1, 55.0, 0.0, s.home[2] - 2.0))),
         mission_ack_is(R.MAV_MISSION_INVALID_PARAM5_X), extra=FENCE),
    Case("mission-ee-pitch", "mission EE waypoint with pitch 85 deg (beyond the arm)", "ground",
         upload(with_bad_ee(lambda s: ee_item(s, 1, 0.45, 0.1, s.home[2] - 2.0, pitch=85.0))),
         mission_ack_is(R.MAV_MISSION_INVALID_PARAM3)),
    Case("mission-inf-param", "mission NAV_WAYPOINT with param1 (hold) = +inf", "ground",
         upload(with_bad_ee(lambda s: s.item(1, REL_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, INF, 0, 0, NAN, z=2.0))),
         mission_ack_is(R.MAV_MISSION_INVALID_PARAM1)),
    Case("mission-nan-z", "mission NAV_WAYPOINT with z = NaN in a position frame", "ground",
         upload(with_bad_ee(lambda s: s.item(1, REL_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, NAN, z=NAN))),
         mission_ack_is(R.MAV_MISSION_INVALID_PARAM7)),
    Case("mission-bad-frame", "mission NAV_WAYPOINT in frame 4 (LOCAL_ENU)", "ground",
         upload(with_bad_ee(lambda s: s.item(1, M.MAV_FRAME_LOCAL_ENU, M.MAV_CMD_NAV_WAYPOINT, z=2.0))),
         mission_ack_is(R.MAV_MISSION_UNSUPPORTED_FRAME)),
    Case("mission-unsupported", "mission item MAV_CMD_USER_1 (31010)", "ground",
         upload(with_bad_ee(lambda s: s.item(1, M.MAV_FRAME_MISSION, 31010))),
         mission_ack_is(R.MAV_MISSION_UNSUPPORTED)),
    Case("param-range", "PARAM_SET MIS_TAKEOFF_ALT = 100 (range 0.3..20 m)", "ground",
         param_set("MIS_TAKEOFF_ALT", 100.0), both(param_error_is(2), text_has("MIS_TAKEOFF_ALT"))),
    Case("param-nan", "PARAM_SET MIS_TAKEOFF_ALT = NaN", "ground", param_set("MIS_TAKEOFF_ALT", NAN),
         param_error_is(2)),
    Case("param-type", "PARAM_SET NAV_DLL_ACT as REAL32 2.0 (declared INT32)", "ground",
         param_set("NAV_DLL_ACT", 2.0), param_error_is(7)),
    Case("param-unknown", "PARAM_SET of an unknown name NO_SUCH_PARAM", "ground", param_set("NO_SUCH_PARAM", 1.0),
         both(param_error_is(1), lambda s, m: not s.replies("PARAM_VALUE", m) or pytest.fail("PARAM_VALUE"))),
    Case("request-unknown", "REQUEST_MESSAGE for message id 9999", "ground",
         cmd(M.MAV_CMD_REQUEST_MESSAGE, 9999), ack_is(M.MAV_CMD_REQUEST_MESSAGE, R.MAV_RESULT_DENIED)),
    Case("interval-unknown", "SET_MESSAGE_INTERVAL for message id 9999", "ground",
         cmd(M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 100_000),
         ack_is(M.MAV_CMD_SET_MESSAGE_INTERVAL, R.MAV_RESULT_FAILED)),  # PX4: no stream for it
    Case("unknown-command", "COMMAND_LONG 31999 (unknown command)", "ground", cmd(31999, 1),
         ack_is(31999, R.MAV_RESULT_UNSUPPORTED)),
    Case("speed-50", "DO_CHANGE_SPEED 50 m/s", "ground", cmd(M.MAV_CMD_DO_CHANGE_SPEED, 1, 50, -1, 0),
         ack_is(M.MAV_CMD_DO_CHANGE_SPEED, R.MAV_RESULT_DENIED)),
    Case("set-mode-no-custom", "SET_MODE message with base_mode 0 (no custom-mode flag)", "ground",
         message(lambda s: M.MAVLink_set_mode_message(1, 0, 5 << 16)), text_has("SET_MODE")),
    Case("attitude-thrust", "SET_ATTITUDE_TARGET (mask 7) with thrust 2.0", "ground",
         message(lambda s: att_sp([1.0, 0.0, 0.0, 0.0], 2.0)), text_has("invalid attitude")),
    Case("actuator-inf", "DO_SET_ACTUATOR with param7 (actuator set) = +inf", "ground",
                      cmd(M.MAV_CMD_DO_SET_ACTUATOR, 0.5, NAN, NAN, NAN, NAN, NAN, INF),
                      ack_is(M.MAV_CMD_DO_SET_ACTUATOR, R.MAV_RESULT_DENIED)),
    Case("heartbeat-stop", "SET_MESSAGE_INTERVAL(HEARTBEAT, -1)", "ground",
                      cmd(M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, -1),
                      lambda s, m: heartbeat_rate_after(s) >= 0.5 or pytest.fail("heartbeat stopped"),
                      unchanged=True),
    Case("broadcast-arm", "COMMAND_LONG arm broadcast to target system 0", "ground",
                      cmd(ARM, 1, target=(0, 0)), nothing),
]

FLYING = [
    Case("disarm-in-air", "disarm (400, p1 = 0) while hovering", "flying", cmd(ARM, 0),
         both(ack_is(ARM, R.MAV_RESULT_TEMPORARILY_REJECTED), text_has("Disarming denied"))),
    Case("actuator-range", "DO_SET_ACTUATOR p1 = 1.5", "flying", cmd(M.MAV_CMD_DO_SET_ACTUATOR, 1.5, NAN, NAN,
                                                                    NAN, NAN, NAN, 0),
         both(ack_is(M.MAV_CMD_DO_SET_ACTUATOR, R.MAV_RESULT_DENIED), text_has("outside -1..1"))),
    Case("ee-fence", "45080 EE waypoint 60 m north (GF_MAX_HOR_DIST 50 m)", "flying",
         lambda s: s.send(s.command_long(EE_WAYPOINT, 0, 0, 0, 0, *ee_here(s, dn=60.0))),
         both(ack_is(EE_WAYPOINT, R.MAV_RESULT_DENIED), text_has("GF_MAX_HOR")), extra=FENCE),
    Case("ee-floor", "45080 EE waypoint at home level (below EE_MIN_ALT)", "flying",
         lambda s: s.send(s.command_long(EE_WAYPOINT, 0, 0, 0, 0, *ee_here(s)[:2], s.home[2])),
         both(ack_is(EE_WAYPOINT, R.MAV_RESULT_DENIED), text_has("minim"))),
    Case("ee-pitch", "45080 EE waypoint with pitch 85 deg", "flying",
         lambda s: s.send(s.command_long(EE_WAYPOINT, 0, 0, 85, 0, *ee_here(s, dn=0.05))),
         both(ack_is(EE_WAYPOINT, R.MAV_RESULT_DENIED), text_has("pitch"))),
    Case("ee-nan", "45080 EE waypoint with every param NaN", "flying", cmd(EE_WAYPOINT, *[NAN] * 7),
         both(ack_is(EE_WAYPOINT, R.MAV_RESULT_DENIED), text_has("finite"))),
    Case("reposition-fence", "DO_REPOSITION 60 m north (GF_MAX_HOR_DIST 50 m)", "flying",
         cmd_int(M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_INT, NAN, 1, where=lambda s: (60.0, 0.0, 2.0)),
         both(ack_is(M.MAV_CMD_DO_REPOSITION, R.MAV_RESULT_DENIED), text_has("GF_MAX_HOR")), extra=FENCE),
    Case("reposition-lat", "DO_REPOSITION to latitude 91 deg", "flying",
         cmd_int(M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_INT, NAN, 1, NAN, NAN, 910_000_000, 85_455_940, 490.0),
         ack_is(M.MAV_CMD_DO_REPOSITION, R.MAV_RESULT_DENIED)),
    Case("reposition-up", "DO_REPOSITION 30 m above home (GF_MAX_VER_DIST 20 m)", "flying",
         cmd_int(M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_INT, NAN, 1, where=lambda s: (0.0, 0.0, 30.0)),
         both(ack_is(M.MAV_CMD_DO_REPOSITION, R.MAV_RESULT_DENIED), text_has("GF_MAX_VER")), extra=FENCE),
    Case("stabilized-in-air", "DO_SET_MODE [129, 7, 0] (STABILIZED) while hovering", "flying",
         cmd(M.MAV_CMD_DO_SET_MODE, 129, 7, 0),
         ack_is(M.MAV_CMD_DO_SET_MODE, R.MAV_RESULT_TEMPORARILY_REJECTED)),
    Case("speed-nan", "DO_CHANGE_SPEED with speed NaN", "flying", cmd(M.MAV_CMD_DO_CHANGE_SPEED, 1, NAN, -1, 0),
         ack_is(M.MAV_CMD_DO_CHANGE_SPEED, R.MAV_RESULT_DENIED)),
    Case("attitude-nan", "SET_ATTITUDE_TARGET with a NaN quaternion while in hold", "flying",
         message(lambda s: att_sp([NAN, 0.0, 0.0, 0.0], 0.5)), text_has("invalid attitude")),
]

OFFBOARD = [
    Case("sp-nan", "SET_POSITION_TARGET_LOCAL_NED (mask 2552) with x = NaN", "offboard",
         message(lambda s: pos_sp(NAN, 0.0, s.extra_hold[2])), text_has("non-finite")),
    Case("sp-fence", "position setpoint 60 m north (GF_MAX_HOR_DIST 50 m)", "offboard",
         message(lambda s: pos_sp(60.0, 0.0, s.extra_hold[2])), text_has("rejected", "GF_MAX_HOR"), extra=FENCE),
    Case("sp-ceiling", "position setpoint 25 m above home (GF_MAX_VER_DIST 20 m)", "offboard",
         message(lambda s: pos_sp(0.0, 0.0, s.home[2] - 25.0)), text_has("rejected", "GF_MAX_VER"), extra=FENCE),
    Case("sp-vel-nan", "velocity setpoint (mask 2503) with vz = NaN", "offboard",
         message(lambda s: pos_sp(0, 0, 0, mask=2503, vx=0.5, vz=NAN)), text_has("non-finite")),
    Case("sp-frame", "SET_POSITION_TARGET_LOCAL_NED in frame 3 (GLOBAL_RELATIVE_ALT)", "offboard",
         message(lambda s: pos_sp(1.0, 0.0, s.extra_hold[2], frame=3)), text_has("frame 3")),
    Case("sp-force", "acceleration setpoint with the FORCE bit (512) set (mask 2623)", "offboard",
         message(lambda s: pos_sp(0.0, 0.0, 0.0, mask=2623)), text_has("force")),
    Case("att-rates-nan", "SET_ATTITUDE_TARGET body-rate setpoint (mask 128) with a NaN roll rate", "offboard",
         message(lambda s: att_sp([1.0, 0.0, 0.0, 0.0], 0.5, mask=128, rates=(NAN, 0.0, 0.0))),
         text_has("body-rate")),
    Case("att-thrust-body", "SET_ATTITUDE_TARGET with THRUST_BODY_SET (mask 32)", "offboard",
         message(lambda s: att_sp([1.0, 0.0, 0.0, 0.0], 0.5, mask=32 | 7)), text_has("thrust_body")),
    Case("ee-sp-floor", "SET_END_EFFECTOR_POSITION_TARGET 0.2 m below home level", "offboard",
         message(lambda s: ee_sp(*ee_here(s)[:2], s.home[2] + 0.2)), text_has("EE target rejected", "below")),
    Case("ee-sp-nan", "SET_END_EFFECTOR_POSITION_TARGET with y = NaN", "offboard",
         message(lambda s: ee_sp(ee_here(s)[0], NAN, ee_here(s)[2])), text_has("EE target rejected", "finite")),
    Case("ee-sp-fence", "SET_END_EFFECTOR_POSITION_TARGET 60 m north (GF_MAX_HOR_DIST 50 m)", "offboard",
         message(lambda s: ee_sp(*ee_here(s, dn=60.0))), text_has("EE target rejected", "GF_MAX_HOR"), extra=FENCE),
    Case("ee-sp-pitch", "SET_END_EFFECTOR_POSITION_TARGET with pitch 85 deg", "offboard",
         message(lambda s: ee_sp(*ee_here(s, dn=0.05), pitch=math.radians(85))), text_has("EE target rejected",
                                                                                          "pitch")),
]


# -- the runner ------------------------------------------------------------------------------------------

def start(make_sim, kind, params=None):
    sim = make_sim("ground", overrides=params)
    sim.fly(0.5)
    if kind == "ground":
        return sim
    sim.takeoff(settle_s=2.0)
    if kind == "offboard":
        hold = sim.pos
        sim.extra_hold = hold
        sim.send(pos_sp(*hold))
        assert sim.set_mode(6, 0).result == R.MAV_RESULT_ACCEPTED
        for _ in range(10):
            sim.send(pos_sp(*hold))
            sim.fly(0.05)
    return sim


def setpoint_of(sim):
    """What the body setpoint asks for (not when it was sent): position, velocity, acceleration, yaw."""
    sp = sim.core.bus.trajectory_setpoint
    return None if sp is None else tuple(str(v) for v in (*sp.pos_ned_m, *sp.vel_ned_m_s, *sp.acc_ned_m_s2, sp.yaw_rad))


def snapshot(sim):
    return {"armed": sim.armed, "nav": sim.nav, "landed_state": sim.commander.landed_state,
            "mission": sim.vehicle.missions.items(0), "params": sim.params.as_dict(),
            "trajectory_setpoint": setpoint_of(sim), "ee_target": sim.core.bus.ee_target,
            "joint_target": sim.core.bus.joint_target}


def ids(cases):
    return [c.values[0].id if hasattr(c, "values") else c.id for c in cases]


@pytest.mark.parametrize("case", GROUND + FLYING + OFFBOARD, ids=ids(GROUND + FLYING + OFFBOARD))
def test_bad_input_gets_its_reply_and_leaves_the_vehicle_as_it_was(case, make_sim, bad_input_table, replies_text):
    # Given a vehicle landed and disarmed, hovering in hold, or in OFFBOARD at a streamed setpoint
    sim = start(make_sim, case.start, case.extra.get("params"))
    before = snapshot(sim)
    p0 = sim.truth_pos
    moved = [0.0, 0.0]  # horizontal, vertical (truth)
    hold = getattr(sim, "extra_hold", None)

    def watch(s):
        p = s.truth_pos
        moved[0] = max(moved[0], math.hypot(p[0] - p0[0], p[1] - p0[1]))
        moved[1] = max(moved[1], abs(p[2] - p0[2]))

    # When the bad input arrives (the OFFBOARD setpoint stream goes on around it)
    mark = sim.mark()
    case.act(sim)
    if case.start == "offboard":
        for _ in range(int(case.observe_s / 0.05)):
            sim.send(pos_sp(*hold))
            sim.fly(0.05, hook=watch)
    else:
        sim.fly(case.observe_s, hook=watch)
    after = f"{sim.describe()}, moved {moved[0] * 1000:.0f} mm sideways / {moved[1] * 1000:.0f} mm vertically"
    if case.note:
        after += f" ({case.note})"
    bad_input_table.add(case.tried, replies_text(sim, mark), after)
    # Then the reply is the proper one ...
    case.expect(sim, mark)
    # ... and the vehicle is as it was
    if case.unchanged:
        now = snapshot(sim)
        for key in ("armed", "nav", "landed_state", "mission", "params", "trajectory_setpoint", "ee_target",
                    "joint_target"):
            if key in ("trajectory_setpoint", "ee_target") and case.start == "ground":
                continue  # on the ground the reference follows the resting vehicle
            assert now[key] == before[key], (key, before[key], now[key])
        limit = (0.01, 0.01) if case.start == "ground" else (0.05, 0.08)
        assert moved[0] < limit[0] and moved[1] < limit[1], moved
