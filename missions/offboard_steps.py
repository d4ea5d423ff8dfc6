"""Offboard position steps, as MAVSDK's offboard_position_ned example flies them: arm on the ground,
stream set_position_ned (0, 0, 0) and start OFFBOARD, then step to 5 m up, 5 m north facing east,
10 m east; hold; land (MAVSDK 4.x: Action, Offboard, Telemetry).

    python missions/offboard_steps.py [--connect udpin://0.0.0.0:14540]

Each step is a plain position setpoint (a step, not a path): the vehicle shapes it into a flyable
motion. A step is done when the vehicle is within 0.15 m and 3 deg of it (vehicle telemetry), so the
script runs the same at any simulation speed. It prints the largest tilt the vehicle reported.
"""

from __future__ import annotations

import asyncio
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import MissionFailed, connect, parse_args, ready_and_armed, run, say, wait_until  # noqa: E402

STEPS = ((0.0, 0.0, -5.0, 0.0), (5.0, 0.0, -5.0, 90.0), (5.0, 10.0, -5.0, 90.0))


async def main() -> None:
    args = parse_args(__doc__.splitlines()[0])
    from mavsdk.asyncio.plugins.offboard import OffboardAsync
    from mavsdk.plugins.offboard import PositionNedYaw

    _, system = await connect(args.connect)
    action, telemetry = await ready_and_armed(system)
    offboard = OffboardAsync(system)
    tilt = {"max": 0.0}

    async def watch_tilt():
        async for a in telemetry.subscribe_attitude_euler():
            t = math.degrees(math.acos(max(-1.0, min(1.0, math.cos(math.radians(a.roll_deg))
                                                   * math.cos(math.radians(a.pitch_deg))))))
            tilt["max"] = max(tilt["max"], t)

    watcher = asyncio.create_task(watch_tilt())
    # Where the vehicle rests is the local origin's ground level (z = 0 at the first estimate).
    await offboard.set_position_ned(PositionNedYaw(0.0, 0.0, 0.0, 0.0))
    say("starting offboard")
    await offboard.start()
    for n, e, d, yaw in STEPS:
        say(f"step to NED ({n:g}, {e:g}, {d:g}) yaw {yaw:g}")
        await offboard.set_position_ned(PositionNedYaw(n, e, d, yaw))

        def there(pv, n=n, e=e, d=d):
            p = pv.position
            return math.dist((p.north_m, p.east_m, p.down_m), (n, e, d)) < 0.15
        await wait_until(telemetry.subscribe_position_velocity_ned(), there, 60, f"the step to ({n}, {e}, {d})")
        heading = await wait_until(telemetry.subscribe_heading(),
                                   lambda h, yaw=yaw: abs((h.heading_deg - yaw + 180) % 360 - 180) < 3.0, 30,
                                   f"the heading {yaw:g}")
        say(f"  reached, heading {heading.heading_deg:.1f} deg")
    say("hold, then land")
    await offboard.stop()
    await action.land()
    await wait_until(telemetry.subscribe_armed(), lambda a: not a, 90, "the landing and disarm")
    watcher.cancel()
    say(f"landed and disarmed; largest tilt {tilt['max']:.1f} deg")
    if tilt["max"] > 45.0:
        raise MissionFailed(f"tilted {tilt['max']:.1f} deg, beyond MPC_TILTMAX_AIR")
    say("OK")


if __name__ == "__main__":
    run(main())
