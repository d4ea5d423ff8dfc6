"""The paper's task as a mission: take off to 2 m, end-effector waypoint to the paper's target
(0.77587, 0.5, 1.3816) m in the paper's frame = NED (0.77587, -0.5, -1.3816), hold, land.
Prints the final end-effector error the vehicle reports, the mean of its last 5 s of holding
(MAVSDK 4.x, MissionRaw + MavlinkDirect).

    python missions/paper_reach.py [--connect udpin://0.0.0.0:14540] [--hold 15] [--max-error-mm 2]
"""

from __future__ import annotations

import asyncio
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import MissionFailed, connect, ee_states, parse_args, ready_and_armed, run, say, wait_until  # noqa: E402

EE_TARGET_NED_M = (0.77587, -0.5, -1.3816)
NAV_TAKEOFF, NAV_LAND, EE_WAYPOINT = 22, 21, 45080
FRAME_LOCAL_NED, FRAME_GLOBAL_RELATIVE_ALT_INT = 1, 6


def mission_items(hold_s: float, accept_m: float):
    from mavsdk.plugins.mission_raw import MissionItem

    nan = math.nan
    n, e, d = EE_TARGET_NED_M
    return [
        MissionItem(0, FRAME_GLOBAL_RELATIVE_ALT_INT, NAV_TAKEOFF, 1, 1, nan, nan, nan, nan, 0, 0, 2.0, 0),
        # Local NED in MISSION_ITEM_INT: x, y in metres * 1e4; EE pitch 0 and yaw 0 degrees.
        MissionItem(1, FRAME_LOCAL_NED, EE_WAYPOINT, 0, 1, hold_s, accept_m, 0.0, 0.0,
                    round(n * 1e4), round(e * 1e4), d, 0),
        MissionItem(2, FRAME_GLOBAL_RELATIVE_ALT_INT, NAV_LAND, 0, 1, nan, nan, nan, nan, 0, 0, 0.0, 0),
    ]


async def main() -> None:
    args = parse_args(__doc__.splitlines()[0], lambda ap: (
        ap.add_argument("--hold", type=float, default=15.0, help="seconds to hold at the target"),
        ap.add_argument("--max-error-mm", type=float, default=2.0, help="fail above this final EE error")))
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync

    _, system = await connect(args.connect)
    mission = MissionRawAsync(system)
    say("uploading: takeoff 2 m, end-effector waypoint, land")
    await mission.upload_mission(mission_items(args.hold, 0.002))
    latest: dict = {}
    errors: list[tuple[int, float]] = []  # (time_usec, position_error) while a target is active

    async def watch_ee():
        async for s in ee_states(system):
            latest.update(s)
            err = s.get("position_error")
            if err is not None and err == err:
                errors.append((s["time_usec"], err))

    watcher = asyncio.create_task(watch_ee())
    action, telemetry = await ready_and_armed(system)
    say("starting the mission")
    await mission.start_mission()
    final_mm = None
    async for p in mission.subscribe_mission_progress():
        say(f"mission item {p.current}/{p.total}")
        if p.current >= 2:  # the end-effector waypoint is done: its hold ended now
            # The last error while the target was active: by the time this progress callback runs,
            # a newer END_EFFECTOR_STATE (landing: no target, NaN error) may already be in `latest`.
            final_mm = errors[-1][1] * 1000.0 if errors else None
            break
    if final_mm is None:
        raise MissionFailed("no end-effector state received")
    # One sample jitters by about a millimetre with the sensor noise, so the final error is the
    # mean over the last 5 s of the hold (the number a log of the same flight gives too).
    t_end = errors[-1][0] if errors else 0
    window = [e for t, e in errors if t >= t_end - 5_000_000]
    mean_mm = 1000.0 * sum(window) / len(window) if window else float("nan")
    say(f"final end-effector error {mean_mm:.3f} mm (mean of the last 5 s; last sample {final_mm:.3f} mm) "
        f"at NED {tuple(round(x, 4) for x in latest['position'])}")
    await wait_until(telemetry.subscribe_armed(), lambda a: not a, 90, "the landing and disarm")
    watcher.cancel()
    say("landed and disarmed")
    if not mean_mm <= args.max_error_mm:
        raise MissionFailed(f"final end-effector error {mean_mm:.3f} mm above {args.max_error_mm:g} mm")
    say("OK")


if __name__ == "__main__":
    run(main())
