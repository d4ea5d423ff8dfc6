"""Take off to MIS_TAKEOFF_ALT, hover, land, wait for the disarm: the old gRPC API (mavsdk-grpc,
which starts its bundled mavsdk_server), as MAVSDK-Python scripts before the native binding.

    python missions/takeoff_and_land_grpc.py [--connect udpin://0.0.0.0:14540] [--hover 3]
"""

from __future__ import annotations

import asyncio
import signal
import socket
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import MissionFailed, parse_args, run, say, wait_until  # noqa: E402

CONNECT_TIMEOUT_S = 30.0


def free_tcp_port() -> int:
    """A free localhost port for mavsdk_server's gRPC socket (the default 50051 may be taken by
    another script running at the same time)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def main() -> None:
    args = parse_args(__doc__.splitlines()[0], lambda ap: (
        ap.add_argument("--hover", type=float, default=3.0, help="seconds to hover"),
        ap.add_argument("--grpc-port", type=int, default=0, help="mavsdk_server gRPC port (0: a free one)")))
    from mavsdk_grpc import System

    drone = System(port=args.grpc_port or free_tcp_port())
    say(f"starting mavsdk_server, waiting for a vehicle on {args.connect}")
    try:
        # mavsdk_server opens its gRPC port only once it has found a vehicle: connect() waits until then.
        try:
            await asyncio.wait_for(drone.connect(system_address=args.connect), CONNECT_TIMEOUT_S)
        except asyncio.TimeoutError:
            raise MissionFailed(f"no vehicle on {args.connect} within {CONNECT_TIMEOUT_S:g} s") from None
        await wait_until(drone.core.connection_state(), lambda s: s.is_connected, 30, f"a vehicle on {args.connect}")
        say("connected; waiting for the vehicle to be ready (position estimate, home)")
        await wait_until(drone.telemetry.health(), lambda h: h.is_global_position_ok and h.is_home_position_ok
                         and h.is_local_position_ok, 60, "a position estimate and home")
        say("arming")
        await drone.action.arm()
        say("taking off")
        await drone.action.takeoff()
        await wait_until(drone.telemetry.in_air(), bool, 30, "the vehicle to be in the air")
        pos = await wait_until(drone.telemetry.position(), lambda p: p.relative_altitude_m > 1.5, 30,
                               "the takeoff altitude")
        say(f"in the air at {pos.relative_altitude_m:.2f} m; hovering {args.hover:g} s")
        await asyncio.sleep(args.hover)
        say("landing")
        await drone.action.land()
        await wait_until(drone.telemetry.in_air(), lambda a: not a, 60, "the landing")
        await wait_until(drone.telemetry.armed(), lambda a: not a, 30, "the disarm after landing")
        say("landed and disarmed: OK")
    finally:
        drone._stop_mavsdk_server()  # also registered atexit; stop it now so the UDP port is free


if __name__ == "__main__":
    # SIGTERM (the launcher stopping its --run command) must unwind too, or the mavsdk_server child
    # outlives the script and keeps the UDP port.
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    run(main())
