"""Offboard and pilot-input messages, read as PX4's mavlink receiver reads them. Sans-IO.

    result = parse_setpoint(msg, vehicle, now_us)   # OffboardSetpoint, or a str saying why not
    inp = parse_manual_control(msg, now_us)         # ManualInput
    fix = parse_follow_target(msg, vehicle, now_us) # TargetFix, or a str

SET_POSITION_TARGET_LOCAL_NED (PX4 handle_message_set_position_target_local_ned):
- MAV_FRAME_LOCAL_NED: each of x, y, z, vx, vy, vz, afx, afy, afz is NaN ("not controlled")
  where its type_mask bit says ignore, the value otherwise;
- MAV_FRAME_BODY_NED: velocity and acceleration are rotated from the vehicle's heading frame
  (forward, right, down) to NED (an ignored component counts as 0 unless all are ignored); the
  position is ignored, as PX4. Differs: PX4 rotates by the whole attitude, which turns every tilt
  into a vertical velocity; on this airframe (no drag to balance it) that makes a body-velocity
  flight sink or climb by itself (the offboard_velocity_body example, flown so, descends about
  0.15 m/s while circling until it hits the ground), so only the heading rotates them here, as
  ArduPilot and MAVLink's heading-aligned reading of the frame do;
- yaw and yaw rate: NaN where their bits (1024, 2048) say ignore;
- another frame: refused ("frame N unsupported"); nothing set: refused ("invalid"); acceleration
  with FORCE_SET (512): refused ("force not supported"); a non-finite value that is not ignored,
  or a position outside the geofence: refused (PX4 takes them; here the setpoint is dropped and
  the vehicle keeps the last one, the rule missions and reposition use too).
SET_POSITION_TARGET_GLOBAL_INT: the position (latitude, longitude 1e7, altitude AMSL in
MAV_FRAME_GLOBAL_INT, above home in _RELATIVE_ALT_INT; terrain frames need a terrain estimate,
refused) only if none of x, y, z is ignored, else all NaN; velocity, acceleration, yaw as above.
SET_ATTITUDE_TARGET (PX4 handle_message_set_attitude_target): an attitude (bit 128 clear) with
the body yaw rate as feed-forward unless ignored, else body rates (roll and pitch bits clear);
thrust 0..1 unless bit 64 ignores it (then the last thrust is kept); THRUST_BODY_SET (bit 32) is
refused (this airframe has collective thrust only). SET_END_EFFECTOR_POSITION_TARGET (the
dialect): a local NED or global end-effector target, yaw / pitch kept where masked.
"""

from __future__ import annotations

import math

from mavlink_dialect import mavlink as M

from autopilot.kinematics import quat_to_euler_zyx
from autopilot.modes.follow_target import TargetFix
from autopilot.modes.manual import ManualInput
from autopilot.modes.offboard import OffboardSetpoint
from autopilot.topics import AttitudeTarget, EeTarget, TrajectorySetpoint

NAN = math.nan
NAN3 = (NAN, NAN, NAN)
POS_IGNORE = 0b111
VEL_IGNORE = 0b111 << 3
ACC_IGNORE = 0b111 << 6
FORCE_SET = 512
YAW_IGNORE = 1024
YAW_RATE_IGNORE = 2048
ATT_ROLL_RATE_IGNORE, ATT_PITCH_RATE_IGNORE, ATT_YAW_RATE_IGNORE = 1, 2, 4
ATT_THRUST_BODY_SET, ATT_THROTTLE_IGNORE, ATT_ATTITUDE_IGNORE = 32, 64, 128


def global_to_local(commander, x, y, z, is_int: bool, frame):
    """(n, e, d) of a global position (x, y degrees, or degrees * 1e7 when `is_int`; z AMSL, or
    above home in the relative-altitude frames), or a str saying why not."""
    c = commander
    if c.origin is None:
        return "no global position origin yet"
    lat = x * 1e-7 if is_int else x
    lon = y * 1e-7 if is_int else y
    if not all(math.isfinite(t) for t in (lat, lon, z)):
        return "position must be finite"
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        return "latitude/longitude out of range"
    n, e, d = c.origin.to_local(lat, lon, z)
    if frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
        d = (c.home or (0.0, 0.0, 0.0))[2] - z
    return (n, e, d)


def _masked(values, mask: int, first_bit: int) -> tuple[float, float, float]:
    return tuple(NAN if mask & (1 << (first_bit + i)) else float(values[i]) for i in range(3))


def _yaw_fields(msg, mask: int) -> tuple[float, float]:
    return (NAN if mask & YAW_IGNORE else float(msg.yaw), NAN if mask & YAW_RATE_IGNORE else float(msg.yaw_rate))


def _used_values(msg, mask: int, body: bool) -> list[float]:
    """The fields the type_mask does not ignore (a body-frame position is never used)."""
    fields = ((msg.x, msg.y, msg.z) if hasattr(msg, "x") else (0.0, 0.0, 0.0)) + (msg.vx, msg.vy, msg.vz) + (
        msg.afx, msg.afy, msg.afz)
    return [v for i, v in enumerate(fields) if not mask & (1 << i) and not (body and i < 3)]


def _trajectory(msg, vehicle, now_us: int):
    mid = msg.get_msgId()
    c = vehicle.commander
    mask = msg.type_mask
    acc_given = mask & ACC_IGNORE != ACC_IGNORE
    if acc_given and mask & FORCE_SET:
        return "Offboard: force setpoints not supported"
    if mid == M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT:
        if mask & POS_IGNORE:
            pos = NAN3
        else:
            if msg.coordinate_frame not in (M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
                return f"Offboard: global frame {msg.coordinate_frame} unsupported"
            pos = global_to_local(c, msg.lat_int, msg.lon_int, msg.alt, True, msg.coordinate_frame)
            if isinstance(pos, str):
                return f"Offboard: {pos}"
        vel = _masked((msg.vx, msg.vy, msg.vz), mask, 3)
        acc = _masked((msg.afx, msg.afy, msg.afz), mask, 6)
    elif msg.coordinate_frame == M.MAV_FRAME_LOCAL_NED:
        pos = _masked((msg.x, msg.y, msg.z), mask, 0)
        vel = _masked((msg.vx, msg.vy, msg.vz), mask, 3)
        acc = _masked((msg.afx, msg.afy, msg.afz), mask, 6)
    elif msg.coordinate_frame == M.MAV_FRAME_BODY_NED:
        st = vehicle.core.bus.state
        yaw = st.yaw_rad if st is not None else 0.0
        cy, sy = math.cos(yaw), math.sin(yaw)
        rot = ((cy, -sy, 0.0), (sy, cy, 0.0), (0.0, 0.0, 1.0))

        def body(values, first_bit):
            if mask & (0b111 << first_bit) == 0b111 << first_bit:
                return NAN3
            v = [0.0 if mask & (1 << (first_bit + i)) else float(values[i]) for i in range(3)]
            return tuple(rot[i][0] * v[0] + rot[i][1] * v[1] + rot[i][2] * v[2] for i in range(3))

        pos = NAN3
        vel = body((msg.vx, msg.vy, msg.vz), 3)
        acc = body((msg.afx, msg.afy, msg.afz), 6)
    else:
        return f"Offboard: frame {msg.coordinate_frame} unsupported"
    yaw, yaw_rate = _yaw_fields(msg, mask)
    yaw = yaw if math.isfinite(yaw) or math.isinf(yaw) else NAN
    used = _used_values(msg, mask, msg.coordinate_frame == M.MAV_FRAME_BODY_NED) \
        if mid == M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED else [*vel, *acc]
    if not all(math.isfinite(v) for v in used if v == v or mid == M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED) \
            or math.isinf(yaw) or math.isinf(yaw_rate):
        return "Offboard: non-finite setpoint ignored"
    if not any(math.isfinite(v) for v in (*pos, *vel, *acc)):
        return "Offboard: SET_POSITION_TARGET invalid (everything ignored)"
    if any(math.isfinite(v) for v in pos):
        check = tuple(p if math.isfinite(p) else q for p, q in zip(pos, c.offboard_position_reference()))
        reason = c.geofence_violation(check)
        if reason:
            return f"Offboard setpoint rejected: {reason}"
    return OffboardSetpoint(now_us, "trajectory", TrajectorySetpoint(now_us, pos, vel, acc, yaw, yaw_rate))


def _attitude(msg, vehicle, now_us: int):
    mask = msg.type_mask
    if mask & ATT_THRUST_BODY_SET:
        return "Offboard: thrust_body setpoints not supported (collective thrust only)"
    last = vehicle.commander.offboard
    last_thrust = last.data.thrust if last is not None and last.kind == "attitude" else vehicle.params["MPC_THR_HOVER"]
    thrust = last_thrust if mask & ATT_THROTTLE_IGNORE else msg.thrust
    if not (math.isfinite(thrust) and 0.0 <= thrust <= 1.0):
        return "Offboard: invalid attitude setpoint ignored (thrust outside 0..1)"
    rates = (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)
    if not mask & ATT_ATTITUDE_IGNORE:
        q = tuple(msg.q)
        norm = math.sqrt(sum(x * x for x in q)) if all(math.isfinite(x) for x in q) else 0.0
        if not 0.5 < norm < 1.5:
            return "Offboard: invalid attitude setpoint ignored (quaternion)"
        yaw, pitch, roll = quat_to_euler_zyx(tuple(x / norm for x in q))
        yaw_rate = NAN if mask & ATT_YAW_RATE_IGNORE or not math.isfinite(rates[2]) else rates[2]
        return OffboardSetpoint(now_us, "attitude", AttitudeTarget(now_us, roll, pitch, yaw, thrust,
                                                                   yaw_rate_rad_s=yaw_rate))
    if not (mask & ATT_ROLL_RATE_IGNORE or mask & ATT_PITCH_RATE_IGNORE):
        used = [NAN if mask & (1 << i) else r for i, r in enumerate(rates)]
        if not all(math.isfinite(r) for r in used if r == r) or any(r != r for i, r in enumerate(rates)
                                                                     if not mask & (1 << i)):
            return "Offboard: invalid body-rate setpoint ignored"
        return OffboardSetpoint(now_us, "attitude", AttitudeTarget(
            now_us, thrust=thrust, roll_rate_rad_s=used[0], pitch_rate_rad_s=used[1],
            yaw_rate_rad_s=0.0 if used[2] != used[2] else used[2]))
    return "Offboard: SET_ATTITUDE_TARGET ignores attitude and body rates"


def _end_effector(msg, vehicle, now_us: int):
    c = vehicle.commander
    if msg.coordinate_frame == M.MAV_FRAME_LOCAL_NED:
        pos = (msg.x, msg.y, msg.z)
    elif msg.coordinate_frame in (M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
        pos = global_to_local(c, msg.lat_int, msg.lon_int, msg.z, True, msg.coordinate_frame)
        if isinstance(pos, str):
            return f"Offboard EE target: {pos}"
    else:
        return f"Offboard EE target: frame {msg.coordinate_frame} unsupported"
    cur = vehicle.core.bus.ee_target
    yaw = (cur.yaw_rad if cur else 0.0) if msg.type_mask & 1 else msg.yaw
    pitch = (cur.pitch_rad if cur else 0.0) if msg.type_mask & 2 else msg.pitch
    target = EeTarget(tuple(pos), yaw, pitch)
    problem = c.ee_target_problem(target)
    if problem:
        return f"Offboard EE target rejected: {problem}"
    return OffboardSetpoint(now_us, "ee", target)


SETPOINT_MESSAGES = {
    M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: _trajectory,
    M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT: _trajectory,
    M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET: _attitude,
    M.MAVLINK_MSG_ID_SET_END_EFFECTOR_POSITION_TARGET: _end_effector,
}


def parse_setpoint(msg, vehicle, now_us: int) -> OffboardSetpoint | str:
    return SETPOINT_MESSAGES[msg.get_msgId()](msg, vehicle, now_us)


def parse_manual_control(msg, now_us: int) -> ManualInput:
    return ManualInput.from_manual_control(now_us, msg.x, msg.y, msg.z, msg.r)


def parse_follow_target(msg, vehicle, now_us: int) -> TargetFix | str:
    c = vehicle.commander
    pos = global_to_local(c, msg.lat, msg.lon, msg.alt, True, M.MAV_FRAME_GLOBAL_INT)
    if isinstance(pos, str):
        return f"Follow target: {pos}"
    vel = tuple(float(v) if math.isfinite(v) else 0.0 for v in msg.vel)
    return TargetFix(now_us, pos, vel)
