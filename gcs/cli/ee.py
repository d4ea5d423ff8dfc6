"""`amv-gcs ee`: end-effector commands (MAV_CMD_NAV_END_EFFECTOR_WAYPOINT, 45080)."""

from __future__ import annotations

import math
from enum import Enum
from typing import Annotated

import typer

from clitools import fail
from gcs.cli.common import NAN, M, VehicleFailure, _finite, command, say, vehicle
from gcs.protocol import AUTOPILOT_COMPID, ParamRead
from gcs.session import Session, SessionError
from gcs.state import FINAL_WINDOW_S

ee_app = typer.Typer(help="End-effector commands.")


class Frame(str, Enum):
    local = "local"
    glob = "global"


@ee_app.command("goto", context_settings={"ignore_unknown_options": True})
def ee_goto(
    x: Annotated[float, typer.Argument(metavar="X", help="North m (local) or latitude deg (global).")],
    y: Annotated[float, typer.Argument(metavar="Y", help="East m (local) or longitude deg (global).")],
    z: Annotated[float, typer.Argument(metavar="Z", help="Down m (local) or altitude above home m (global).")],
    yaw: Annotated[float | None, typer.Option(help="End-effector yaw, degrees (default: keep).")] = None,
    pitch: Annotated[float | None, typer.Option(help="End-effector pitch, degrees (default: keep).")] = None,
    frame: Annotated[Frame, typer.Option(help="local: NED metres from the local origin; global: lat, lon, "
                                              "altitude above home.")] = Frame.local,
    accept: Annotated[float, typer.Option(help="Acceptance radius, m (0: the vehicle's EE_ACC_RAD).")] = 0.0,
    hold_s: Annotated[float, typer.Option("--hold", help="Hold time at the target, s (with --wait: keep "
                                                          "watching this long after reaching it).")] = 0.0,
    wait: Annotated[bool, typer.Option("--wait", help="Wait until the end effector is within the acceptance "
                                                      "radius (and --hold), print the final error.")] = False,
    wait_timeout: Annotated[float, typer.Option(help="Seconds --wait may take.")] = 120.0,
) -> None:
    """Send the end effector to a point (MAV_CMD_NAV_END_EFFECTOR_WAYPOINT, 45080)."""
    for name, v in (("X", x), ("Y", y), ("Z", z), ("--yaw", yaw), ("--pitch", pitch), ("--accept", accept),
                    ("--hold", hold_s), ("--wait-timeout", wait_timeout)):
        _finite(name, v)
    if accept < 0 or hold_s < 0:
        fail("--accept and --hold must not be negative")
    if frame is Frame.glob and not (-90 <= x <= 90 and -180 <= y <= 180):
        fail(f"global frame: X is a latitude (-90..90) and Y a longitude (-180..180), got {x:g} {y:g}")
    params = [hold_s, accept, NAN if pitch is None else pitch, NAN if yaw is None else yaw]
    with vehicle() as s:
        if frame is Frame.local:
            command(s, M.MAV_CMD_NAV_END_EFFECTOR_WAYPOINT, params + [x, y, z], "end-effector goto")
        else:
            command(s, M.MAV_CMD_NAV_END_EFFECTOR_WAYPOINT, params + [round(x * 1e7), round(y * 1e7), z],
                    "end-effector goto", frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT)
        if not wait:
            say(f"vehicle {s.sysid}: end effector going to {x:g} {y:g} {z:g} ({frame.value})")
            return
        radius = accept if accept > 0 else _ee_acceptance(s)
        final, mean = _wait_ee(s, (x, y, z) if frame is Frame.local else None, radius, hold_s, wait_timeout)
        p, tg = final.position, final.target
        window = min(FINAL_WINDOW_S, hold_s)
        say(f"vehicle {s.sysid}: end effector at {p[0]:+.4f} {p[1]:+.4f} {p[2]:+.4f} m NED (target "
            f"{tg[0]:+.4f} {tg[1]:+.4f} {tg[2]:+.4f}): position error {final.position_error * 1000:.3f} mm "
            f"(mean of the last {window:g} s: {mean * 1000:.3f} mm), attitude error "
            f"{math.degrees(final.attitude_error):.3f} deg, vehicle time {final.time_usec * 1e-6:.3f} s")


def _ee_acceptance(s: Session) -> float | None:
    """The vehicle's EE_ACC_RAD, or None (then the END_EFFECTOR_STATE status REACHED decides)."""
    try:
        t = s.run(ParamRead(s.sysid, AUTOPILOT_COMPID, name="EE_ACC_RAD", retries=1))
    except SessionError:
        return None
    return float(t.param.value)


def _wait_ee(s: Session, target_local, radius: float | None, hold_s: float, timeout_s: float):
    """(END_EFFECTOR_STATE, mean position error over the last FINAL_WINDOW_S of the hold) once the error
    is within ``radius`` and then ``hold_s`` of vehicle time passed."""
    reached_at: list[int] = []
    last: list = []
    held: list[tuple[int, float]] = []  # (time_usec, position_error) since reaching

    def ok(m) -> bool:
        if m.get_type() != "END_EFFECTOR_STATE":
            return False
        if not all(math.isfinite(v) for v in m.target):
            return False
        if target_local is not None and max(abs(a - b) for a, b in zip(m.target, target_local)) > 1e-3:
            return False  # not our target (yet)
        if m.status == 3:
            raise VehicleFailure("end-effector goto: the vehicle reports the target unreachable")
        last[:] = [m]
        if not reached_at:
            inside = m.position_error <= radius if radius is not None else m.status == 2
            if not inside:
                return False
            reached_at.append(m.time_usec)
        held.append((m.time_usec, m.position_error))
        return (m.time_usec - reached_at[0]) * 1e-6 >= hold_s

    what = f"the end effector within {radius * 1000:.3g} mm" if radius is not None else "the end effector"
    try:
        final = s.wait_for(ok, timeout_s, what + (f" and a {hold_s:g} s hold" if hold_s else ""))
    except SessionError as e:
        if last:
            raise SessionError(f"{e} (last position error {last[0].position_error * 1000:.3f} mm)") from None
        raise
    end = held[-1][0]
    window = [err for t, err in held if (end - t) * 1e-6 <= FINAL_WINDOW_S]
    return final, sum(window) / len(window)
