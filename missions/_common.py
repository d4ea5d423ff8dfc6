"""Shared plumbing of the mission scripts: argument parsing, connecting with MAVSDK 4.x (the
native binding), waiting for the vehicle, and clean failure messages.

A vehicle with a MAVLink signing key (README "Security") refuses MAVSDK's commands: MAVSDK cannot
sign (it reads the vehicle's signed telemetry, so it connects, and then every command times out).
Two ways to fly one:

- let the API link take unsigned frames, on this host only:
  ``amv-sitl --signing KEY --unsigned-link api --run "python missions/takeoff_and_land.py"``, or on a
  vehicle of its own ``amv-autopilot --unsigned-link api --bind api=127.0.0.1``;
- or go by pymavlink, which signs: ``amv-gcs --key-file KEY mission upload missions/paper_reach.plan``
  then ``amv-gcs --key-file KEY mission start --wait`` (the paper's mission), or a script with
  ``mavutil.mavlink_connection(...).setup_signing(bytes.fromhex(open(KEY).read()))``.
"""

from __future__ import annotations

import argparse
import asyncio
import sys

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

DEFAULT_URL = "udpin://0.0.0.0:14540"
SIGNED_VEHICLE = ("A vehicle with a signing key refuses MAVSDK (it cannot sign): run it with --unsigned-link api "
                  "(amv-sitl --signing KEY --unsigned-link api), or use amv-gcs --key-file KEY (see missions/_common.py).")


class MissionFailed(Exception):
    pass


def parse_args(description: str, extra=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=description, epilog=SIGNED_VEHICLE)
    ap.add_argument("--connect", default=DEFAULT_URL, help=f"MAVSDK connection URL (default {DEFAULT_URL})")
    ap.add_argument("--timeout", type=float, default=120.0, help="give up after this many seconds")
    if extra is not None:
        extra(ap)
    return ap.parse_args()


def say(msg: str) -> None:
    print(msg, flush=True)


async def connect(url: str, timeout_s: float = 30.0):
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await mavsdk.add_any_connection(url)
    say(f"waiting for a vehicle on {url}")
    system = await mavsdk.first_autopilot(timeout_s)
    if system is None:
        raise MissionFailed(f"no vehicle on {url} within {timeout_s:g} s")
    return mavsdk, system


async def wait_until(agen, pred, timeout_s: float, what: str):
    async def _wait():
        async for v in agen:
            if pred(v):
                return v
    try:
        return await asyncio.wait_for(_wait(), timeout_s)
    except asyncio.TimeoutError:
        raise MissionFailed(f"timed out after {timeout_s:g} s waiting for {what}") from None


async def ready_and_armed(system, timeout_s: float = 60.0):
    action, telemetry = ActionAsync(system), TelemetryAsync(system)
    say("waiting for the vehicle to be ready (position estimate, home)")
    await wait_until(telemetry.subscribe_health(), lambda h: h.is_global_position_ok and h.is_home_position_ok
                     and h.is_local_position_ok, timeout_s, "a position estimate and home")
    say("arming")
    await action.arm()
    return action, telemetry


def finite3(v) -> bool:
    """A 3-vector of finite numbers (END_EFFECTOR_STATE fields are NaN without a target)."""
    return v is not None and len(v) == 3 and all(isinstance(x, (int, float)) and x == x and abs(x) != float("inf")
                                                 for x in v)


async def take_off(action, telemetry, min_alt_m: float = 1.8) -> None:
    """Take off (to MIS_TAKEOFF_ALT) and wait until the vehicle holds up there."""
    say("taking off")
    await action.takeoff()
    await wait_until(telemetry.subscribe_in_air(), bool, 30, "the vehicle to be in the air")
    await wait_until(telemetry.subscribe_position(), lambda p: p.relative_altitude_m > min_alt_m, 30,
                     "the takeoff altitude")
    await wait_until(telemetry.subscribe_flight_mode(), lambda m: m.name == "HOLD", 30, "the hold after takeoff")


def run(main_coro) -> None:
    try:
        asyncio.run(main_coro)
    except MissionFailed as e:
        print(f"FAILED: {e}", file=sys.stderr)
        sys.exit(1)
    except Exception as e:  # MAVSDK errors carry the result the vehicle gave
        print(f"FAILED: {type(e).__name__}: {e}", file=sys.stderr)
        sys.exit(1)


def dialect_xml() -> str:
    """The dialect as one self-contained XML, as MAVSDK's MavlinkDirect wants it."""
    from mavlink_dialect import STANDALONE_XML

    return STANDALONE_XML.read_text()


async def ee_states(system):
    """END_EFFECTOR_STATE messages (the dialect) as dicts, via MavlinkDirect."""
    import json

    from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync

    md = MavlinkDirectAsync(system)
    await md.load_custom_xml(dialect_xml())
    async for msg in md.subscribe_message("END_EFFECTOR_STATE"):
        yield json.loads(msg.fields_json)
