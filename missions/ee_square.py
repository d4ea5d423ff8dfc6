"""Trace a square with the end-effector: take off, fly a mission of four end-effector waypoints
(MAV_CMD_NAV_END_EFFECTOR_WAYPOINT 45080, local NED) at a fixed end-effector altitude in front of
the vehicle, hold at each corner, then land. Prints the end-effector error at every corner, from
the vehicle's END_EFFECTOR_STATE (MAVSDK 4.x: Action, MissionRaw, MavlinkDirect).

    python missions/ee_square.py [--connect udpin://0.0.0.0:14540] [--side 0.3] [--ahead 0.125]
                                 [--down D] [--hold 2] [--max-error-mm 5]

The square lies in the horizontal plane, centred `--ahead` metres in front of where the
end-effector is after takeoff (along the vehicle's heading), at that end-effector altitude unless
`--down` gives a local NED down (m); with the stowed arm after the 2 m takeoff the centre is about
NED (0.4, 0, -2.1).

A corner counts as reached when the END_EFFECTOR_STATE stream showed that corner as the vehicle's
end-effector target and the end-effector within --max-error-mm of it (the vehicle itself advances
once it is within --accept-mm). For each corner the script prints that best error and the error
at the end of the hold: the RMS of the end-effector error over the last second of the hold, with
the last and the worst sample of that second. The vehicle starts a hold the first time the
end-effector enters the acceptance radius, which after a 0.3 m step can be while it still
overshoots, so a 2 s hold may end before the end-effector has settled; that is reported as a
note (and fails the run with --require-settled).
"""

from __future__ import annotations

import asyncio
import math
import sys
from collections import deque
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import (  # noqa: E402
    MissionFailed, connect, ee_states, finite3, parse_args, ready_and_armed, run, say, take_off, wait_until,
)

EE_WAYPOINT = 45080
FRAME_LOCAL_NED = 1
EE_STATE_HZ = 10  # END_EFFECTOR_STATE rate on the API link (simulated time)


def corners(center, heading_rad: float, side: float):
    """The square's corners (NED): front-left, front-right, back-right, back-left."""
    h = side / 2.0
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    return [(center[0] + c * fwd - s * right, center[1] + s * fwd + c * right, center[2])
            for fwd, right in ((h, -h), (h, h), (-h, h), (-h, -h))]


def mission_items(points, hold_s: float, accept_m: float, yaw_deg: float):
    from mavsdk.plugins.mission_raw import MissionItem

    # Local NED in MISSION_ITEM_INT: x, y in metres * 1e4, z in metres; EE pitch 0, yaw = heading.
    return [MissionItem(i, FRAME_LOCAL_NED, EE_WAYPOINT, 1 if i == 0 else 0, 1, hold_s, accept_m, 0.0, yaw_deg,
                        round(n * 1e4), round(e * 1e4), d, 0)
            for i, (n, e, d) in enumerate(points)]


def _fmt(p) -> str:
    return "(" + ", ".join(f"{v:.4f}" for v in p) + ")"


class CornerLog:
    """Per target: the samples of the last second, the best and the last error."""

    def __init__(self, n_recent: int):
        self.recent: deque = deque(maxlen=n_recent)
        self.best = math.inf
        self.last = math.nan
        self.samples = 0

    def add(self, pos, err: float) -> None:
        self.recent.append(pos)
        self.best = min(self.best, err)
        self.last = err
        self.samples += 1

    def rms_error(self, target) -> float:
        if not self.recent:
            return math.nan
        return math.sqrt(sum(math.dist(p, target) ** 2 for p in self.recent) / len(self.recent))

    def max_recent_error(self, target) -> float:
        return max((math.dist(p, target) for p in self.recent), default=math.nan)


async def main() -> None:
    args = parse_args(__doc__.splitlines()[0], lambda ap: (
        ap.add_argument("--side", type=float, default=0.3, help="side of the square (m)"),
        ap.add_argument("--ahead", type=float, default=0.125,
                        help="centre this far in front of the end-effector after takeoff (m)"),
        ap.add_argument("--down", type=float, default=None,
                        help="local NED down of the square (m; default: the end-effector's after takeoff)"),
        ap.add_argument("--hold", type=float, default=2.0, help="seconds to hold at each corner"),
        ap.add_argument("--accept-mm", type=float, default=3.0, help="waypoint acceptance radius (mm)"),
        ap.add_argument("--max-error-mm", type=float, default=5.0,
                        help="a corner counts as reached when the end-effector came this close"),
        ap.add_argument("--require-settled", action="store_true",
                        help="also fail when the error at the end of a hold is above --max-error-mm")))
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync

    _, system = await connect(args.connect)
    mission = MissionRawAsync(system)
    flying: dict = {}  # "action" once armed
    try:
        await fly(args, system, mission, flying)
    except Exception:
        if "action" in flying:
            await land_after_failure(flying["action"])
        raise


async def land_after_failure(action) -> None:
    """A failed run must not leave the vehicle hovering: command LAND (best effort)."""
    try:
        await asyncio.wait_for(action.land(), 5)
        say("run failed: LAND commanded")
    except Exception:
        pass


async def fly(args, system, mission, flying: dict) -> None:
    latest: dict = {}
    logs: dict[int, CornerLog] = {}  # per corner
    n_recent = max(1, round(min(1.0, args.hold) * EE_STATE_HZ))

    pts: list[tuple[float, float, float]] = []  # the corners, once known

    def corner_of(tgt) -> int | None:
        """Which corner a reported target is (the vehicle's copy is quantised to 0.1 mm)."""
        return next((i for i, p in enumerate(pts) if math.dist(tgt, p) < 1e-3), None)

    diverged: list[str] = []

    async def watch_ee():
        async for s in ee_states(system):
            latest.clear()
            latest.update(s)
            tgt, err, pos = s.get("target"), s.get("position_error"), s.get("position")
            if not (finite3(tgt) and finite3(pos) and isinstance(err, float)):
                continue
            i = corner_of(tgt)
            if i is None:
                continue
            log = logs.setdefault(i, CornerLog(n_recent))
            log.add(pos, err)
            # Corners are at most ~0.45 m from where the end-effector comes from: farther is a divergence.
            if err > max(0.6, 1.5 * args.side) and not diverged:
                diverged.append(f"the end-effector diverged: {err:.2f} m from corner {i + 1} {_fmt(tgt)}")

    watcher = asyncio.create_task(watch_ee())
    action, telemetry = await ready_and_armed(system)
    flying["action"] = action
    await take_off(action, telemetry)
    await asyncio.sleep(0.5)
    if not finite3(latest.get("position")):
        raise MissionFailed("no END_EFFECTOR_STATE received")
    ee0 = latest["position"]
    heading = (await wait_until(telemetry.subscribe_heading(), lambda h: True, 10, "the heading")).heading_deg
    psi = math.radians(heading)
    down = ee0[2] if args.down is None else args.down
    center = (ee0[0] + args.ahead * math.cos(psi), ee0[1] + args.ahead * math.sin(psi), down)
    pts[:] = corners(center, psi, args.side)
    say(f"end-effector after takeoff at NED {_fmt(ee0)}, heading {heading:.1f} deg; "
        f"square of {args.side:g} m centred at NED {_fmt(center)}")
    for i, p in enumerate(pts):
        say(f"  corner {i + 1}: NED {_fmt(p)}")
    say(f"uploading 4 end-effector waypoints (hold {args.hold:g} s, accept {args.accept_mm:g} mm)")
    await mission.upload_mission(mission_items(pts, args.hold, args.accept_mm / 1000.0, heading))
    say("starting the mission")
    await mission.start_mission()
    await wait_until(telemetry.subscribe_flight_mode(), lambda m: m.name == "MISSION", 10, "MISSION mode")

    async def progress():
        async for p in mission.subscribe_mission_progress():
            say(f"mission item {p.current}/{p.total}")

    prog = asyncio.create_task(progress())
    reported: dict[int, tuple[float, float, float, float]] = {}  # rms, last, best, worst (mm)

    def report_done(upto: int) -> None:
        for i in range(upto):
            log = logs.get(i)
            if i in reported or log is None:
                continue
            rms_mm, max_mm = log.rms_error(pts[i]) * 1e3, log.max_recent_error(pts[i]) * 1e3
            reported[i] = (rms_mm, log.last * 1e3, log.best * 1e3, max_mm)
            verdict = "reached" if log.best * 1e3 <= args.max_error_mm else "NOT reached"
            say(f"corner {i + 1} at NED {_fmt(pts[i])}: {verdict}, best end-effector error {log.best * 1e3:.3f} mm; "
                f"end of the hold: end-effector error {rms_mm:.3f} mm (RMS over the last "
                f"{len(log.recent) / EE_STATE_HZ:g} s; last sample {log.last * 1e3:.3f} mm, worst {max_mm:.3f} mm)")

    async def follow():
        # A corner is done once the target has moved on to the next one; the mission is done
        # when the vehicle leaves MISSION (it holds after the last item).
        async for m in telemetry.subscribe_flight_mode():
            if diverged:
                raise MissionFailed(diverged[0])
            cur = latest.get("target")
            if finite3(cur):
                idx = corner_of(cur)
                if idx is not None:
                    report_done(idx)
            if m.name != "MISSION":
                return m

    try:
        mode = await asyncio.wait_for(follow(), 90)
    except asyncio.TimeoutError:
        raise MissionFailed(diverged[0] if diverged else "the mission did not finish within 90 s") from None
    prog.cancel()
    await asyncio.sleep(0.2)
    report_done(4)
    if mode.name != "HOLD":
        raise MissionFailed(f"the mission ended in {mode.name}, not in HOLD")
    say("mission finished; landing")
    await action.land()
    await wait_until(telemetry.subscribe_in_air(), lambda a: not a, 60, "the landing")
    await wait_until(telemetry.subscribe_armed(), lambda a: not a, 30, "the disarm after landing")
    watcher.cancel()
    say("landed and disarmed")
    for i in range(4):
        if i not in reported:
            raise MissionFailed(f"corner {i + 1} was never the end-effector target")
    best = [reported[i][2] for i in range(4)]
    settled = [reported[i][0] for i in range(4)]
    say(f"best errors (mm): {', '.join(f'{e:.3f}' for e in best)}; at the end of the holds (mm): "
        f"{', '.join(f'{e:.3f}' for e in settled)}")
    for i in range(4):
        if best[i] > args.max_error_mm:
            raise MissionFailed(f"corner {i + 1} not reached: best end-effector error {best[i]:.3f} mm "
                                f"above {args.max_error_mm:g} mm")
    unsettled = [i for i in range(4) if settled[i] > args.max_error_mm]
    for i in unsettled:
        say(f"note: corner {i + 1} still settling at the end of the {args.hold:g} s hold ({settled[i]:.3f} mm)")
    if unsettled and args.require_settled:
        i = unsettled[0]
        raise MissionFailed(f"end-effector error {settled[i]:.3f} mm at the end of the hold at corner {i + 1} "
                            f"above {args.max_error_mm:g} mm")
    say("OK")


if __name__ == "__main__":
    run(main())
