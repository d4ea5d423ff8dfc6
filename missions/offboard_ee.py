"""Offboard end-effector control: take off, stream the dialect's SET_END_EFFECTOR_POSITION_TARGET
at 20 Hz, switch to OFFBOARD, move the end-effector along a short straight line, check the error the
vehicle reports, stop streaming, land (MAVSDK 4.x: Action, Telemetry, MavlinkDirect).

    python missions/offboard_ee.py [--connect udpin://0.0.0.0:14540] [--length 0.2] [--duration 5]
                                   [--hold-first] [--max-error-mm 5]

The line starts where the end-effector is after takeoff and runs `--length` metres to the vehicle's
right; it is paced over `--duration` seconds of vehicle time (the END_EFFECTOR_STATE clock, so
the path is the same at any simulation speed). The mode switches are MAV_CMD_DO_SET_MODE
COMMAND_LONGs sent with MavlinkDirect.send_command: OFFBOARD = [1|128, 6, 0], Hold = [1|128, 4, 3].
After the check the stream stops; by default the vehicle is expected to leave OFFBOARD for Hold
through its offboard-loss failsafe (COM_OF_LOSS_T), with --hold-first the script switches to Hold
before it stops streaming.
"""

from __future__ import annotations

import asyncio
import json
import math
import sys
import time
from collections import deque
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import (  # noqa: E402
    MissionFailed, connect, dialect_xml, ee_states, finite3, parse_args, ready_and_armed, run, say, take_off,
    wait_until,
)

MAV_CMD_DO_SET_MODE = 176
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MAV_MODE_FLAG_SAFETY_ARMED = 1, 128
PX4_OFFBOARD, PX4_AUTO, PX4_AUTO_LOITER = 6, 4, 3
FRAME_LOCAL_NED = 1
MAV_RESULT = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
              5: "IN_PROGRESS", 6: "CANCELLED"}
STREAM_HZ = 20.0
EE_STATE_HZ = 10  # END_EFFECTOR_STATE rate on the API link (vehicle time)


def _fmt(p) -> str:
    return "(" + ", ".join(f"{v:.4f}" for v in p) + ")"


async def main() -> None:
    args = parse_args(__doc__.splitlines()[0], lambda ap: (
        ap.add_argument("--length", type=float, default=0.2, help="length of the line (m)"),
        ap.add_argument("--duration", type=float, default=5.0, help="seconds (vehicle time) to run the line"),
        ap.add_argument("--settle", type=float, default=3.0, help="seconds (vehicle time) at the end point "
                                                                  "before the check"),
        ap.add_argument("--hold-first", action="store_true", help="switch to Hold before stopping the stream "
                                                                  "instead of relying on the failsafe"),
        ap.add_argument("--max-error-mm", type=float, default=5.0, help="fail above this final EE error")))
    _, system = await connect(args.connect)
    flying: dict = {}  # "action" once armed
    try:
        await fly(args, system, flying)
    except Exception:
        if "action" in flying:  # a failed run must not leave the vehicle hovering
            try:
                await asyncio.wait_for(flying["action"].land(), 5)
                say("run failed: LAND commanded")
            except Exception:
                pass
        raise


async def fly(args, system, flying: dict) -> None:
    from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
    from mavsdk.plugins.mavlink_direct import MavlinkMessage

    sysid = await system.get_system_id()
    md = MavlinkDirectAsync(system)
    await md.load_custom_xml(dialect_xml())  # SET_END_EFFECTOR_POSITION_TARGET is the dialect's
    latest: dict = {}
    recent: deque = deque(maxlen=EE_STATE_HZ)  # (position, target) of the last second

    async def watch_ee():
        async for s in ee_states(system):
            latest.clear()
            latest.update(s)
            if finite3(s.get("position")) and finite3(s.get("target")):
                recent.append((s["position"], s["target"]))

    watcher = asyncio.create_task(watch_ee())

    async def set_mode(main_mode: int, sub_mode: int, what: str) -> None:
        # MavlinkDirect: the message's own system/component ids are MAVSDK's (245/190 by default);
        # the target ids fill the message's target_system/target_component.
        cmd = MavlinkMessage(message_name="COMMAND_LONG", system_id=245, component_id=190,
                             target_system_id=sysid, target_component_id=1,
                             fields_json=json.dumps({
                                 "target_system": sysid, "target_component": 1, "command": MAV_CMD_DO_SET_MODE,
                                 "confirmation": 0,
                                 "param1": float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV_MODE_FLAG_SAFETY_ARMED),
                                 "param2": float(main_mode), "param3": float(sub_mode),
                                 "param4": 0.0, "param5": 0.0, "param6": 0.0, "param7": 0.0}))
        ack = json.loads((await md.send_command(cmd)).fields_json)
        result = ack.get("result")
        say(f"DO_SET_MODE {what} [{MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV_MODE_FLAG_SAFETY_ARMED}, {main_mode}, "
            f"{sub_mode}]: {MAV_RESULT.get(result, result)}")
        if result != 0:
            raise MissionFailed(f"DO_SET_MODE {what} refused: {MAV_RESULT.get(result, result)}")

    action, telemetry = await ready_and_armed(system)
    flying["action"] = action
    await take_off(action, telemetry)
    await asyncio.sleep(0.3)
    if not finite3(latest.get("position")):
        raise MissionFailed("no END_EFFECTOR_STATE received")
    start = list(latest["position"])
    heading = (await wait_until(telemetry.subscribe_heading(), lambda h: True, 10, "the heading")).heading_deg
    psi = math.radians(heading)
    right = (-math.sin(psi), math.cos(psi))
    end = [start[0] + args.length * right[0], start[1] + args.length * right[1], start[2]]
    say(f"end-effector at NED {_fmt(start)}, heading {heading:.1f} deg; line of {args.length:g} m to NED {_fmt(end)}")

    setpoint = list(start)
    t_boot = time.monotonic()
    sent = {"n": 0, "errors": 0}
    streaming = {"on": True}

    async def stream():
        period = 1.0 / STREAM_HZ
        nxt = time.monotonic()
        while streaming["on"]:
            fields = {"time_boot_ms": int((time.monotonic() - t_boot) * 1000) & 0xFFFFFFFF,
                      "target_system": sysid, "target_component": 1, "coordinate_frame": FRAME_LOCAL_NED,
                      "type_mask": 0, "x": setpoint[0], "y": setpoint[1], "z": setpoint[2],
                      "lat_int": 0, "lon_int": 0, "yaw": psi, "pitch": 0.0}
            try:
                await md.send_message(MavlinkMessage(message_name="SET_END_EFFECTOR_POSITION_TARGET",
                                                     system_id=245, component_id=190, target_system_id=sysid,
                                                     target_component_id=1, fields_json=json.dumps(fields)))
                sent["n"] += 1
            except Exception as e:  # keep streaming; count the failures
                sent["errors"] += 1
                if sent["errors"] == 1:
                    say(f"send_message failed: {e}")
            nxt += period
            await asyncio.sleep(max(0.0, nxt - time.monotonic()))

    streamer = asyncio.create_task(stream())
    try:
        say(f"streaming SET_END_EFFECTOR_POSITION_TARGET at {STREAM_HZ:g} Hz")
        while sent["n"] < 10:
            await asyncio.sleep(0.05)
            if sent["errors"] > 5:
                raise MissionFailed("cannot send SET_END_EFFECTOR_POSITION_TARGET")
        await set_mode(PX4_OFFBOARD, 0, "OFFBOARD")
        await wait_until(telemetry.subscribe_flight_mode(), lambda m: m.name == "OFFBOARD", 10, "OFFBOARD mode")
        say("in OFFBOARD; moving the end-effector along the line")

        def vehicle_time() -> float:
            return latest.get("time_usec", 0) * 1e-6

        t0 = vehicle_time()
        last_print = -1
        while True:
            s = min(1.0, (vehicle_time() - t0) / args.duration) if args.duration > 0 else 1.0
            setpoint[:] = [a + (b - a) * s for a, b in zip(start, end)]
            if int(s * 4) != last_print:
                last_print = int(s * 4)
                err = latest.get("position_error")
                say(f"  line {s * 100:3.0f} %: setpoint NED {_fmt(setpoint)}, end-effector error "
                    f"{err * 1000.0 if isinstance(err, float) else float('nan'):.1f} mm")
            if s >= 1.0:
                break
            await asyncio.sleep(0.02)
            if latest.get("status") == 3:
                raise MissionFailed("the vehicle reports the end-effector target unreachable")
        t_end = vehicle_time()
        while vehicle_time() - t_end < args.settle:
            await asyncio.sleep(0.05)
        target_seen = latest.get("target")
        if not (finite3(target_seen) and math.dist(target_seen, end) < 1e-3):
            raise MissionFailed(f"the vehicle's end-effector target is {target_seen}, not the streamed {_fmt(end)}")
        samples = [p for p, t in recent if math.dist(t, end) < 1e-3]
        if not samples:
            raise MissionFailed("no END_EFFECTOR_STATE at the end point")
        rms_mm = math.sqrt(sum(math.dist(p, end) ** 2 for p in samples) / len(samples)) * 1000.0
        last_mm = latest["position_error"] * 1000.0
        worst_mm = max(math.dist(p, end) for p in samples) * 1000.0
        say(f"end of the line: end-effector error {rms_mm:.3f} mm (RMS over the last "
            f"{len(samples) / EE_STATE_HZ:g} s; last sample {last_mm:.3f} mm, worst {worst_mm:.3f} mm)")
        if args.hold_first:
            await set_mode(PX4_AUTO, PX4_AUTO_LOITER, "Hold")
    finally:
        streaming["on"] = False
        await asyncio.gather(streamer, return_exceptions=True)
    say(f"stopped streaming after {sent['n']} setpoints")
    if args.hold_first:
        await wait_until(telemetry.subscribe_flight_mode(), lambda m: m.name == "HOLD", 10, "Hold")
    else:
        say("waiting for the offboard-loss failsafe to switch to Hold")
        t_stop = vehicle_time()
        await wait_until(telemetry.subscribe_flight_mode(), lambda m: m.name != "OFFBOARD", 60,
                         "the offboard-loss failsafe")
        mode = await wait_until(telemetry.subscribe_flight_mode(), lambda m: True, 5, "the flight mode")
        if mode.name != "HOLD":
            raise MissionFailed(f"after the offboard loss the vehicle is in {mode.name}, not Hold")
        say(f"offboard-loss failsafe: {mode.name} after {vehicle_time() - t_stop:.1f} s (vehicle time)")
    say("in Hold; landing")
    await action.land()
    await wait_until(telemetry.subscribe_in_air(), lambda a: not a, 60, "the landing")
    await wait_until(telemetry.subscribe_armed(), lambda a: not a, 30, "the disarm after landing")
    watcher.cancel()
    say("landed and disarmed")
    if rms_mm > args.max_error_mm:
        raise MissionFailed(f"end-effector error {rms_mm:.3f} mm above {args.max_error_mm:g} mm")
    say("OK")


if __name__ == "__main__":
    run(main())
