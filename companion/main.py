"""`amv-companion`: the manipulation stack on a companion computer next to a PX4 flight controller.

    amv-companion --servo-bus DEVICE[:BAUD] [--fc URI] [--api URI] [--gcs URI] [--instance I]
                  [--gains paper|tuned] [--set NAME=VALUE ...] [--params-file FILE]
                  [--clock wall|bus] [--bus-timeout-ms MS] [--fc-tlog FILE]
                  [--fc-latency-ms MS] [--fc-jitter-ms MS] [--fc-loss P] [--scenario FILE] [--mocap URI]

Links (URIs as amv-autopilot's: udp:HOST:PORT binds and answers whoever sends, udpout:HOST:PORT
sends there, serial:DEVICE:BAUD): `--fc` the flight controller (default udp:0.0.0.0:14030+I, the
port PX4 SITL's onboard link sends to; on a vehicle serial:/dev/ttyTHS1:921600 or the like, TELEM2
with MAV_1_CONFIG = TELEM 2, MAV_1_MODE = Onboard); `--api` and `--gcs` the ground links the router
serves (default udpout:127.0.0.1:14540+I for MAVSDK, udpout:127.0.0.1:14550 for QGroundControl;
`none` switches one off). `--servo-bus` the Dynamixel bus (default 1000000 baud).

Clock: `wall` (a vehicle) runs the joint loop at SCH_JNT_HZ on the monotonic clock; `bus` (lockstep
SITL) takes the time from the servos' Realtime Tick and runs one joint cycle per answer, so the
simulator's pace is the loop's. `--fc-latency-ms/--fc-jitter-ms/--fc-loss` (or a scenario's
[fc_link] table) impair the flight-controller link, in the companion's clock; a scenario's
[[targets]] are flown as end-effector gotos from the first moment the vehicle is seen flying.
"""

from __future__ import annotations

import math
import select
import signal
import sys
import time
from pathlib import Path
from typing import Annotated

import typer

from autopilot.mavlink.endpoint import EndpointError, open_endpoint, parse_uri
from autopilot.params import PRESETS, ParamError, ParamStore
from clitools import fail, parse_param_sets, run_app
from companion.impair import Impairment
from companion.onboard import Companion
from companion.scenario import FcLink, ScenarioError, load_fc_link, load_targets
from companion.servo import DynamixelArm, ServoError

app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
CLOCKS = ("wall", "bus")


def log(msg: str) -> None:
    print(f"companion: {msg}", flush=True)


class TickClock:
    """Microseconds from the servos' 15-bit millisecond Realtime Tick, unwrapped."""

    def __init__(self) -> None:
        self.last: int | None = None
        self.ms = 0

    def update(self, tick_ms: int) -> int:
        if self.last is not None:
            self.ms += (tick_ms - self.last) % 32768
        else:
            self.ms = tick_ms
        self.last = tick_ms
        return self.ms * 1000


def parse_bus(text: str) -> tuple[str, int]:
    device, sep, baud = text.rpartition(":")
    if not sep or not baud.isdigit():
        return text, 1_000_000
    return device, int(baud)


def split_frames(data: bytes) -> list[bytes]:
    from gcs.tlog import frame_length

    out, pos = [], 0
    while pos < len(data):
        n = frame_length(data, pos)
        if n is None or pos + n > len(data):
            break
        out.append(data[pos:pos + n])
        pos += n
    return out


@app.command()
def main_command(
    servo_bus: Annotated[str, typer.Option(help="Dynamixel bus DEVICE[:BAUD] (a U2D2; SITL: amv-plant --servo-bus).")],
    fc: Annotated[str | None, typer.Option(help="Flight-controller link URI (default udp:0.0.0.0:14030+I).")] = None,
    api: Annotated[str | None, typer.Option(help="Ground link for MAVSDK (default udpout:127.0.0.1:14540+I; none).")] = None,
    gcs: Annotated[str, typer.Option(help="Ground link for QGroundControl (none to switch it off).")] = "udpout:127.0.0.1:14550",
    instance: Annotated[int, typer.Option(help="Vehicle instance: ports and MAV_SYS_ID = I + 1.")] = 0,
    gains: Annotated[str, typer.Option(help="Gain preset: paper | tuned.")] = "tuned",
    set_: Annotated[list[str], typer.Option("--set", help="Override a parameter: NAME=VALUE.")] = [],  # noqa: B006
    params_file: Annotated[Path | None, typer.Option(help="Load the companion's parameters from and save them to this file.")] = None,
    servo_ids: Annotated[str, typer.Option(help="Servo ids of joints 1 and 2.")] = "1,2",
    clock: Annotated[str, typer.Option(help="wall (a vehicle) | bus (lockstep SITL: the servos' tick).")] = "wall",
    bus_timeout_ms: Annotated[float, typer.Option(help="Shortest wait for a servo's answer (ms).")] = 0.0,
    fc_tlog: Annotated[Path | None, typer.Option(help="Record the flight-controller link as a .tlog.")] = None,
    fc_latency_ms: Annotated[float | None, typer.Option(help="Added one-way latency on the FC link (ms).")] = None,
    fc_jitter_ms: Annotated[float | None, typer.Option(help="Added uniform jitter on the FC link (ms).")] = None,
    fc_loss: Annotated[float | None, typer.Option(help="Datagram loss on the FC link (0..1).")] = None,
    scenario: Annotated[Path | None, typer.Option(help="A scenario's [fc_link] impairment and [[targets]].")] = None,
    mocap: Annotated[str | None, typer.Option(help="Motion capture on the companion: a MAVLink source (udp:...) of "
                                                   "ATT_POS_MOCAP or ODOMETRY, forwarded to EKF2.")] = None,
) -> None:
    """The companion computer's manipulation stack."""
    if not (0 <= instance <= 9):
        fail(f"--instance must be 0..9, got {instance}")
    if clock not in CLOCKS:
        fail(f"unknown clock {clock!r} (choose from {', '.join(CLOCKS)})")
    if gains not in PRESETS:
        fail(f"unknown gain preset {gains!r} (choose from {', '.join(PRESETS)})")
    try:
        ids = tuple(int(x) for x in servo_ids.split(","))
    except ValueError:
        ids = ()
    if len(ids) != 2 or not all(0 <= i <= 252 for i in ids) or ids[0] == ids[1]:
        fail(f"--servo-ids must be two different ids 0..252, got {servo_ids!r}")
    if not (math.isfinite(bus_timeout_ms) and 0 <= bus_timeout_ms <= 60_000):
        fail(f"--bus-timeout-ms must be within 0..60000, got {bus_timeout_ms}")
    link = FcLink()
    targets = ()
    if scenario is not None:
        try:
            link = load_fc_link(scenario)
            targets = load_targets(scenario)
        except ScenarioError as e:
            fail(str(e))
    try:
        link = link.override(fc_latency_ms, fc_jitter_ms, fc_loss)
    except ScenarioError as e:
        fail(str(e))
    overrides = parse_param_sets(set_)
    overrides["MAV_SYS_ID"] = instance + 1
    try:
        params = ParamStore(gains, overrides)
    except ParamError as e:
        fail(str(e))
    uris = {}
    for name, text in (("fc", fc or f"udp:0.0.0.0:{14030 + instance}"),
                       ("api", api or f"udpout:127.0.0.1:{14540 + instance}"), ("gcs", gcs), ("mocap", mocap or "none")):
        if text == "none":
            if name == "fc":
                fail("--fc cannot be none: the companion needs its flight controller")
            continue
        try:
            uris[name] = parse_uri(text)
        except EndpointError as e:
            fail(f"--{name}: {e}")
        if uris[name].scheme in ("tcp", "tcpin"):
            fail(f"--{name}: use udp:, udpout: or serial: (a MAVLink router link)")
    device, baud = parse_bus(servo_bus)
    sys.exit(run(params, instance + 1, uris, device, baud, ids, clock, bus_timeout_ms, fc_tlog, link, targets))


def run(params, system_id: int, uris: dict, device: str, baud: int, ids, clock: str, bus_timeout_ms: float,
        fc_tlog: Path | None, link: FcLink, targets=()) -> int:
    stop = {"flag": False}
    signal.signal(signal.SIGTERM, lambda *a: stop.update(flag=True))
    signal.signal(signal.SIGINT, lambda *a: stop.update(flag=True))
    eps = {}
    for name, uri in uris.items():
        try:
            eps[name] = open_endpoint(uri)
        except OSError as e:
            fail(f"--{name} {uri}: {e.strerror or e} (port busy? another companion instance running?)")
    arm = DynamixelArm(device, baud, ids, params["AM_TAU_MAX_NM"], min_timeout_ms=bus_timeout_ms)
    try:
        arm.open()
    except ServoError as e:
        fail(str(e))
    log(f"servos {ids[0]}, {ids[1]} ({arm.models[ids[0]].name}) on {device} at {baud} baud, current mode, "
        f"limit {params['AM_TAU_MAX_NM']:g} N m")
    ground = tuple(n for n in ("api", "gcs") if n in eps)
    mocap_codec = None
    if "mocap" in eps:
        from mavlink_dialect import Codec

        mocap_codec = Codec(system_id, 191)
    c = Companion(params, system_id, ground=ground)
    c.timeline = list(targets)
    log(f"MAV_SYS_ID {system_id} component 191; flight controller on {uris['fc']}; ground links "
        + ", ".join(f"{n} {uris[n]}" for n in ground) + f"; clock {clock}")
    if link.active:
        log(f"flight-controller link impaired: {link.latency_ms:g} ms latency, {link.jitter_ms:g} ms jitter, "
            f"{link.loss * 100:g} % loss (seed {link.seed})")
    to_fc = Impairment(int(link.latency_ms * 1000), int(link.jitter_ms * 1000), link.loss, link.seed)
    from_fc = Impairment(int(link.latency_ms * 1000), int(link.jitter_ms * 1000), link.loss, link.seed + 1)
    tlog = None
    if fc_tlog is not None:
        from gcs.tlog import TlogError, TlogWriter

        try:
            tlog = TlogWriter(fc_tlog)
        except TlogError as e:
            fail(str(e))
    ticks = TickClock()
    t0 = time.monotonic_ns()
    period_us = int(round(1e6 / params["SCH_JNT_HZ"]))
    now_us = 0
    next_cycle_us = 0
    by_fd = {ep.fileno(): name for name, ep in eps.items()}

    def wall_us() -> int:
        return (time.monotonic_ns() - t0) // 1000

    def send(name: str, data: bytes) -> None:
        try:
            eps[name].send(data)
        except OSError:
            pass  # nobody listening on a UDP ground port: dropped, as mavlink-router does

    try:
        if clock == "bus":
            arm.request_state()
        while not stop["flag"]:
            if clock == "wall":
                now_us = wall_us()
                if not arm.requested and now_us >= next_cycle_us:
                    next_cycle_us = max(next_cycle_us + period_us, now_us)
                    try:
                        arm.request_state()
                    except OSError as e:
                        log(f"servo bus lost ({e.strerror or e}); stopping")
                        break
            due = [d for d in (to_fc.next_due_us, from_fc.next_due_us) if d is not None]
            timeout = 0.05
            if clock == "wall":
                timeout = max(0.0, min(timeout, (min([next_cycle_us, *due]) - now_us) * 1e-6))
            fds = list(by_fd) + ([arm.fileno()] if arm.requested else [])
            r, _, _ = select.select(fds, [], [], timeout)
            if arm.requested and arm.fileno() in r:
                try:
                    st = arm.read_state()
                except OSError as e:  # the adapter unplugged, or the simulator's bus closed
                    log(f"servo bus lost ({e.strerror or e}); stopping")
                    break
                if st is not None:
                    if clock == "bus":
                        now_us = ticks.update(st.tick_ms)
                    tau = c.servo_cycle(now_us, st.q_rad, st.qdot_rad_s)
                    try:
                        arm.write_torques(tau)
                        if clock == "bus":
                            arm.request_state()  # answered at the plant's next step
                    except OSError as e:
                        log(f"servo bus lost ({e.strerror or e}); stopping")
                        break
                elif clock == "bus":
                    arm.request_state()
            for fd in r:
                name = by_fd.get(fd)
                if name is None:
                    continue
                data = eps[name].recv(0)
                if not data:
                    continue
                if name == "fc":
                    from_fc.push(data, now_us)
                elif name == "mocap":
                    for m in mocap_codec.parse(data, final=True):
                        if m.get_type() in ("ATT_POS_MOCAP", "ODOMETRY"):  # both: x, y, z NED and q (w, x, y, z)
                            c.on_mocap(now_us, (m.x, m.y, m.z), tuple(m.q))
                else:
                    c.receive(name, data, now_us)
            for data in from_fc.pop_due(now_us):
                if tlog is not None:
                    for f in split_frames(data):
                        tlog.write(f, sent=False)
                c.receive("fc", data, now_us)
            for name, data in c.poll(now_us).items():
                if name == "fc":
                    if tlog is not None:
                        for f in split_frames(data):
                            tlog.write(f, sent=True)
                    to_fc.push(data, now_us)
                else:
                    send(name, data)
            for data in to_fc.pop_due(now_us):
                send("fc", data)
    finally:
        arm.close()
        for ep in eps.values():
            ep.close()
        if tlog is not None:
            tlog.close()
            log(f"flight-controller link recorded: {fc_tlog} ({tlog.records} frames)")
        ages = sorted(c.fc.ages_us)
        med = ages[len(ages) // 2] * 1e-3 if ages else float("nan")
        p99 = ages[int(len(ages) * 0.99)] * 1e-3 if ages else float("nan")
        rs = c.router.stats
        log(f"{c.joint_cycles} joint cycles, {arm.rx_errors} servo read errors; state age median {med:.1f} ms, "
            f"p99 {p99:.1f} ms; {c.offboard.sent} setpoints; routed {rs.routed}, filtered to the FC {rs.filtered}, "
            f"to unknown {rs.to_unknown}; FC link lost {from_fc.lost + to_fc.lost} datagrams")
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_app(app, "amv-companion", argv)


if __name__ == "__main__":
    sys.exit(main())
