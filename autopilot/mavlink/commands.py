"""COMMAND_LONG / COMMAND_INT handling as PX4's commander and mavlink module answer it: one
handler per MAV_CMD in `COMMANDS`. Sans-IO.

A handler gets a `Command` (the seven parameters, COMMAND_INT or not, the frame) and the time,
and returns a Result (MAV_RESULT + the reason a refusal's STATUSTEXT gives); it may add reply
messages to `cmd.extra`. Unknown commands are UNSUPPORTED (GroundLinks). The services' own
commands (message intervals and requests: streams.StreamService; MAV_CMD_INJECT_FAILURE) are
answered by GroundLinks before this table; another service adds its actions with
`COMMANDS[MAV_CMD_X] = handler`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

from mavlink_dialect import mavlink as M

from autopilot.commander import ACCEPTED, FORCE_MAGIC, Result
from autopilot.mavlink.offboard import global_to_local
from autopilot.topics import EeTarget


@dataclass
class Command:
    id: int
    p: tuple  # param1..param7 (x, y, z of COMMAND_INT as they came: integers for global frames)
    is_int: bool
    frame: int | None
    extra: list = field(default_factory=list)  # replies besides the COMMAND_ACK


def _position(ground, cmd: Command):
    """A command's global position (p5..p7) in local NED, or a refusal."""
    pos = global_to_local(ground.v.commander, cmd.p[4], cmd.p[5], cmd.p[6], cmd.is_int, cmd.frame)
    return Result(M.MAV_RESULT_DENIED, pos) if isinstance(pos, str) else pos


def arm_disarm(ground, cmd: Command, now_us: int) -> Result:
    c, p = ground.v.commander, cmd.p
    force = round(p[1]) == FORCE_MAGIC if math.isfinite(p[1]) else False
    if p[0] == 1.0:
        return c.arm(now_us, force)
    if p[0] == 0.0:
        return c.disarm(now_us, force)
    return Result(M.MAV_RESULT_UNSUPPORTED, "arm/disarm: param1 must be 0 or 1")


def takeoff(ground, cmd: Command, now_us: int) -> Result:
    alt = cmd.p[6]
    return ground.v.commander.takeoff(now_us, alt if math.isfinite(alt) else math.nan)


def land(ground, cmd: Command, now_us: int) -> Result:
    return ground.v.commander.land(now_us)


def return_to_launch(ground, cmd: Command, now_us: int) -> Result:
    return ground.v.commander.rtl(now_us)


def set_mode(ground, cmd: Command, now_us: int) -> Result:
    p = cmd.p
    if not all(math.isfinite(x) for x in p[:3]):
        return Result(M.MAV_RESULT_DENIED, "set mode: non-finite parameters")
    if int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return ground.v.commander.set_mode(now_us, int(p[1]), int(p[2]))
    return Result(M.MAV_RESULT_UNSUPPORTED, "set mode: only PX4 custom modes are supported")


def reposition(ground, cmd: Command, now_us: int) -> Result:
    p = cmd.p
    flags = int(p[1]) if math.isfinite(p[1]) else 0
    if not flags & 1 or flags & ~1:
        return Result(M.MAV_RESULT_UNSUPPORTED, "reposition: only MAV_DO_REPOSITION_FLAGS_CHANGE_MODE")
    pos = _position(ground, cmd)
    if isinstance(pos, Result):
        return pos
    speed = p[0] if math.isfinite(p[0]) and p[0] > 0 else 0.0
    # param4 is the yaw in radians, as PX4's navigator reads it (MAVSDK's goto_location converts)
    return ground.v.commander.reposition(now_us, pos, p[3] if math.isfinite(p[3]) else math.nan, speed)


def orbit(ground, cmd: Command, now_us: int) -> Result:
    """DO_ORBIT: p1 radius, p2 velocity, p3 yaw behaviour, p5/p6 centre (NaN or 0: here), p7 AMSL."""
    c, p = ground.v.commander, cmd.p
    center = None
    here_xy = (not math.isfinite(p[4]) or not math.isfinite(p[5])) or (p[4] == 0 and p[5] == 0)
    if not here_xy:
        pos = global_to_local(c, p[4], p[5], 0.0, cmd.is_int, M.MAV_FRAME_GLOBAL_INT)
        if isinstance(pos, str):
            return Result(M.MAV_RESULT_DENIED, f"orbit: {pos}")
        center = (pos[0], pos[1])
    alt_d = math.nan
    if math.isfinite(p[6]):
        if c.origin is None:
            return Result(M.MAV_RESULT_DENIED, "orbit: no global position origin yet")
        alt_d = -(p[6] - c.origin.alt_m)
    for v, name in ((p[0], "radius"), (p[1], "velocity"), (p[2], "yaw behaviour")):
        if math.isinf(v):
            return Result(M.MAV_RESULT_DENIED, f"orbit: {name} not finite")
    return c.orbit(now_us, p[0], p[1], p[2], center, alt_d)


def mission_start(ground, cmd: Command, now_us: int) -> Result:
    c = ground.v.commander
    r = c.start_mission(now_us)
    if r.result == M.MAV_RESULT_ACCEPTED and not c.armed:
        c.arm(now_us)
    return r


def set_mission_current(ground, cmd: Command, now_us: int) -> Result:
    seq = int(cmd.p[0]) if math.isfinite(cmd.p[0]) else -1
    if not ground.v.missions.set_current(seq):
        return Result(M.MAV_RESULT_DENIED, f"set mission current: {seq} out of range")
    return ACCEPTED


def set_actuator(ground, cmd: Command, now_us: int) -> Result:
    p = cmd.p
    if math.isinf(p[6]) or (p[6] == p[6] and int(p[6]) != 0):
        return Result(M.MAV_RESULT_DENIED, "set actuator: only actuator set 0 (the arm: p1, p2)")
    return ground.v.commander.set_joints(now_us, p[0], p[1])


def change_speed(ground, cmd: Command, now_us: int) -> Result:
    v, p = ground.v, cmd.p
    if not (math.isfinite(p[1]) and 0 < p[1] <= 20):
        return Result(M.MAV_RESULT_DENIED, "change speed: speed must be in (0, 20] m/s")
    return v.commander.change_speed(now_us, p[1])


def flight_termination(ground, cmd: Command, now_us: int) -> Result:
    return ground.v.commander.terminate(now_us) if cmd.p[0] > 0.5 else ACCEPTED


def end_effector_waypoint(ground, cmd: Command, now_us: int) -> Result:
    v, p = ground.v, cmd.p
    if not getattr(v, "ee_services", True):  # a flight controller only: a command it does not know
        return Result(M.MAV_RESULT_UNSUPPORTED, f"command {cmd.id} not supported")
    if cmd.frame == M.MAV_FRAME_LOCAL_NED or (cmd.frame is None and not cmd.is_int):
        pos = (p[4] * 1e-4, p[5] * 1e-4, p[6]) if cmd.is_int else (p[4], p[5], p[6])
        if not all(math.isfinite(t) for t in pos):
            return Result(M.MAV_RESULT_DENIED, "end-effector target must be finite")
    else:
        pos = _position(ground, cmd)
        if isinstance(pos, Result):
            return pos
    cur = v.core.bus.ee_target  # NaN keeps the current pitch / yaw, as the dialect says
    pitch = math.radians(p[2]) if math.isfinite(p[2]) else (cur.pitch_rad if cur else 0.0)
    yaw = math.radians(p[3]) if math.isfinite(p[3]) else (cur.yaw_rad if cur else v.commander.yaw())
    return v.commander.ee_goto(now_us, EeTarget(pos, yaw, pitch))


def preflight_storage(ground, cmd: Command, now_us: int) -> Result:
    if cmd.p[0] == 1:
        ground.v.params_service.save()
    return ACCEPTED


def reboot_shutdown(ground, cmd: Command, now_us: int) -> Result:
    return Result(M.MAV_RESULT_DENIED if ground.v.commander.armed else M.MAV_RESULT_UNSUPPORTED,
                  "reboot/shutdown: not available in simulation")


Handler = Callable[[object, Command, int], Result]

COMMANDS: dict[int, Handler] = {
    M.MAV_CMD_COMPONENT_ARM_DISARM: arm_disarm,
    M.MAV_CMD_NAV_TAKEOFF: takeoff,
    M.MAV_CMD_NAV_LAND: land,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH: return_to_launch,
    M.MAV_CMD_DO_SET_MODE: set_mode,
    M.MAV_CMD_DO_REPOSITION: reposition,
    M.MAV_CMD_DO_ORBIT: orbit,
    M.MAV_CMD_MISSION_START: mission_start,
    M.MAV_CMD_DO_SET_MISSION_CURRENT: set_mission_current,
    M.MAV_CMD_DO_SET_ACTUATOR: set_actuator,
    M.MAV_CMD_DO_CHANGE_SPEED: change_speed,
    M.MAV_CMD_DO_FLIGHTTERMINATION: flight_termination,
    M.MAV_CMD_NAV_END_EFFECTOR_WAYPOINT: end_effector_waypoint,
    M.MAV_CMD_PREFLIGHT_STORAGE: preflight_storage,
    M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: reboot_shutdown,
}
