"""Take off to MIS_TAKEOFF_ALT, hover, land, wait for the vehicle to disarm (MAVSDK 4.x).

    python missions/takeoff_and_land.py [--connect udpin://0.0.0.0:14540] [--hover 3]
"""

from __future__ import annotations

import asyncio
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import connect, parse_args, ready_and_armed, run, say, wait_until  # noqa: E402


async def main() -> None:
    args = parse_args(__doc__.splitlines()[0], lambda ap: ap.add_argument("--hover", type=float, default=3.0))
    _, system = await connect(args.connect)
    action, telemetry = await ready_and_armed(system)
    say("taking off")
    await action.takeoff()
    await wait_until(telemetry.subscribe_in_air(), bool, 30, "the vehicle to be in the air")
    pos = await wait_until(telemetry.subscribe_position(), lambda p: p.relative_altitude_m > 1.5, 30,
                           "the takeoff altitude")
    say(f"in the air at {pos.relative_altitude_m:.2f} m; hovering {args.hover:g} s")
    await asyncio.sleep(args.hover)
    say("landing")
    await action.land()
    await wait_until(telemetry.subscribe_in_air(), lambda a: not a, 60, "the landing")
    await wait_until(telemetry.subscribe_armed(), lambda a: not a, 30, "the disarm after landing")
    say("landed and disarmed: OK")


if __name__ == "__main__":
    run(main())
