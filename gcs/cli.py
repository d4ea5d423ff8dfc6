"""`amv-gcs`: a command-line ground station for the aerial manipulator (or any PX4-style vehicle).

    amv-gcs [--connect URL] [--sysid N] [--timeout S] COMMAND ...

    status [--once]                       live view on a terminal (Ctrl-C ends), one snapshot otherwise
    arm [--force] [--wait-ready S]        COMPONENT_ARM_DISARM (force: PX4's 21196), optionally after waiting
                                          for SYS_STATUS to report the pre-arm checks passing
    disarm [--force]
    takeoff [--alt M] [--wait]            NAV_TAKEOFF (M above home; default the vehicle's MIS_TAKEOFF_ALT)
    land [--wait] | rtl [--wait] | hold   NAV_LAND, NAV_RETURN_TO_LAUNCH, DO_SET_MODE AUTO.LOITER
    ee goto X Y Z [--yaw D] [--pitch D] [--frame local|global] [--accept M] [--hold S] [--wait]
                                          MAV_CMD_NAV_END_EFFECTOR_WAYPOINT (45080): local NED metres
                                          (COMMAND_LONG), or latitude, longitude, metres above home (global:
                                          COMMAND_INT, frame GLOBAL_RELATIVE_ALT); --wait until the reported
                                          END_EFFECTOR_STATE position_error is within the acceptance radius
                                          (--accept, else the vehicle's EE_ACC_RAD), then --hold S more
                                          seconds of vehicle time; prints the last error and the mean of
                                          the last 5 s (one sample is noise, about +-1 mm here)
    mission upload FILE.plan | download FILE.plan | start [--wait] | clear | status [--once]
    params list [PATTERN] | get NAME | set NAME VALUE | save FILE.params | load FILE.params
    log record OUT.tlog [--duration S] [--rate HZ]   every frame both ways, until Ctrl-C or S seconds
    log plot LOG --out DIR                the paper's Figures 4-11 from a .tlog or an amv-sim output folder
    log export LOG --csv OUT.csv          the same record as CSV

The connection is that of any ground station: by default it listens on UDP 14550 (where PX4 and this
stack send their GCS link), ``udpin://0.0.0.0:14550``; ``udpin:HOST:PORT`` (mavutil style),
``udpout://HOST:PORT`` and ``tcp://HOST:PORT`` work too. With several vehicles on one port, ``--sysid``
picks one (otherwise the first autopilot heard). Commands go out from sysid 255 / compid 190 (as
QGroundControl's), with a GCS HEARTBEAT at 1 Hz while connected.

Exit codes: 0 success; 1 the vehicle refused or did not finish (command denied, no COMMAND_ACK, mission
or parameter rejected, a --wait that timed out, the link lost); 2 a usage problem (bad arguments, a
file that cannot be read or written, no vehicle within --timeout, a busy port); 130 interrupted.
Every failure is one line on stderr.
"""

from __future__ import annotations

import contextlib
import fnmatch
import math
import signal
import sys
import time
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Annotated, Iterator

import typer

from clitools import UserError, fail, run_app
from mavlink_dialect import mavlink

from gcs.links import LinkError, parse_url
from gcs.protocol import (AUTOPILOT_COMPID, TYPE_NAMES, CommandTransaction, MissionClear, MissionDownload,
                          MissionUpload, Param, ParamList, ParamRead, ParamSet, format_param, int_range,
                          value_text)
from gcs.session import NoVehicle, Session, SessionError
from gcs.state import FINAL_WINDOW_S, MISSION_STATES

M = mavlink
PROG = "amv-gcs"
DEFAULT_URL = "udpin://0.0.0.0:14550"
FORCE_MAGIC = 21196
NAN = math.nan
RECORD_STREAMS = (M.MAVLINK_MSG_ID_END_EFFECTOR_STATE, M.MAVLINK_MSG_ID_ARM_JOINT_STATE,
                  M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE)


class VehicleFailure(UserError):
    """The vehicle refused or did not complete: exit code 1."""

    exit_code = 1


app = typer.Typer(add_completion=False, pretty_exceptions_enable=False,
                  help="Command-line ground station (MAVLink, PX4 conventions) for the aerial manipulator.")
ee_app = typer.Typer(help="End-effector commands.")
mission_app = typer.Typer(help="Missions (QGroundControl .plan files).")
params_app = typer.Typer(help="Parameters (QGroundControl .params files).")
log_app = typer.Typer(help="Telemetry logs (.tlog) and the paper's figures.")
app.add_typer(ee_app, name="ee")
app.add_typer(mission_app, name="mission")
app.add_typer(params_app, name="params")
app.add_typer(log_app, name="log")


@dataclass
class Options:
    connect: str
    sysid: int | None
    timeout: float


_opts = Options(DEFAULT_URL, None, 5.0)


@app.callback()
def root(
    connect: Annotated[str, typer.Option("--connect", "-c", envvar="AMV_GCS_CONNECT",
                                         help="Where the vehicle is: udpin://HOST:PORT (listen), udpin:HOST:PORT, "
                                              "udpout://HOST:PORT or tcp://HOST:PORT.")] = DEFAULT_URL,
    sysid: Annotated[int | None, typer.Option("--sysid", min=1, max=254, envvar="AMV_GCS_SYSID",
                                              help="The vehicle's MAVLink system id (default: the first "
                                                   "autopilot heard).")] = None,
    timeout: Annotated[float, typer.Option("--timeout", help="Seconds to wait for the vehicle's HEARTBEAT.")] = 5.0,
) -> None:
    if not (math.isfinite(timeout) and timeout > 0):
        fail(f"--timeout must be a positive number of seconds, got {timeout:g}")
    _opts.connect, _opts.sysid, _opts.timeout = connect, sysid, timeout


# -- plumbing ---------------------------------------------------------------------------------------

def say(text: str) -> None:
    print(text, flush=True)


def note(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


@contextlib.contextmanager
def vehicle(tlog_path: Path | None = None) -> Iterator[Session]:
    """A session connected to the vehicle; failures become one-line errors."""
    from gcs.tlog import TlogError, TlogWriter

    try:
        url = parse_url(_opts.connect)
    except LinkError as e:
        fail(str(e))
    writer = None
    if tlog_path is not None:
        try:
            writer = TlogWriter(tlog_path)
        except TlogError as e:
            fail(str(e))
    try:
        session = Session.open(url, sysid=_opts.sysid, tlog=writer)
    except LinkError as e:
        if writer is not None:
            writer.close()
            _remove_if_empty(tlog_path)
        fail(str(e))
    try:
        try:
            session.connect(_opts.timeout)
        except NoVehicle as e:
            session.close()
            if tlog_path is not None:
                with contextlib.suppress(OSError):
                    tlog_path.unlink()  # nothing of the vehicle in it
            fail(str(e))
        yield session
    except LinkError as e:
        raise VehicleFailure(str(e)) from None
    except SessionError as e:
        raise VehicleFailure(str(e)) from None
    finally:
        session.close()


def _remove_if_empty(path: Path) -> None:
    with contextlib.suppress(OSError):
        if path.stat().st_size == 0:
            path.unlink()


def command(s: Session, cmd: int, params, name: str, frame: int | None = None) -> CommandTransaction:
    t = CommandTransaction(s.sysid, AUTOPILOT_COMPID, cmd, params, name=name, frame=frame)
    return s.run(t)


def _finite(name: str, value: float | None) -> None:
    if value is not None and not math.isfinite(value):
        fail(f"{name} must be a finite number, got {value}")


def _progress(label: str):
    """A progress callback: a rich bar on a terminal (stderr), nothing otherwise. Use as a context."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn

    console = Console(stderr=True)
    if not console.is_terminal:
        return contextlib.nullcontext(lambda fraction, text="": None)

    @contextlib.contextmanager
    def bar():
        with Progress(TextColumn(f"[bold]{label}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                      TextColumn("{task.fields[text]}"), console=console, transient=True) as p:
            task = p.add_task(label, total=1.0, text="")
            yield lambda fraction, text="": p.update(task, completed=fraction, text=text)
    return bar()


# -- vehicle commands -------------------------------------------------------------------------------

@app.command()
def status(
    once: Annotated[bool, typer.Option("--once", help="One snapshot even on a terminal.")] = False,
) -> None:
    """The vehicle's mode, arming, link, battery, position, end effector and arm joints."""
    from rich.console import Console
    from rich.live import Live

    console = Console()
    with vehicle() as s:
        if once or not console.is_terminal:
            _gather(s, 2.5)
            console.print(_status_table(s))
            return
        try:
            with Live(_status_table(s), console=console, refresh_per_second=4) as live:
                while True:
                    s.pump(0.25)
                    live.update(_status_table(s))
        except KeyboardInterrupt:
            pass


def _gather(s: Session, max_s: float) -> None:
    """Listen until the main telemetry has arrived (or ``max_s``)."""
    want = {"HEARTBEAT", "SYS_STATUS", "LOCAL_POSITION_NED", "EXTENDED_SYS_STATE"}
    dialect = {"END_EFFECTOR_STATE", "ARM_JOINT_STATE"}
    end = time.monotonic() + max_s
    while time.monotonic() < end:
        have = set(s.state.latest)
        if want <= have and (dialect <= have or time.monotonic() > end - max_s / 2):
            return
        s.pump(0.1)


def _status_table(s: Session):
    from rich.table import Table

    st = s.state
    table = Table(title=f"vehicle {st.sysid} on {s.url}", show_header=False, title_justify="left")
    table.add_column("section", style="bold")
    table.add_column("field")
    table.add_column("value")
    last = None
    for section, fld, value in st.summary(time.monotonic()):
        table.add_row(section if section != last else "", fld, value)
        last = section
    return table


@app.command()
def arm(
    force: Annotated[bool, typer.Option("--force", help="Skip the pre-arm checks (PX4's 21196).")] = False,
    wait_ready: Annotated[float, typer.Option(help="First wait up to this many seconds for the vehicle to report "
                                                   "its pre-arm checks passing (SYS_STATUS).")] = 0.0,
) -> None:
    """Arm the motors."""
    _finite("--wait-ready", wait_ready)
    if wait_ready < 0:
        fail(f"--wait-ready must not be negative, got {wait_ready:g}")
    with vehicle() as s:
        if wait_ready > 0:
            _wait_ready(s, wait_ready)
        command(s, M.MAV_CMD_COMPONENT_ARM_DISARM, [1, FORCE_MAGIC if force else 0, NAN, NAN, NAN, NAN, NAN], "arm")
        say(f"vehicle {s.sysid}: armed")


def _wait_ready(s: Session, timeout_s: float) -> None:
    """Until SYS_STATUS reports the pre-arm checks healthy (vehicles that do not report them: at once)."""
    bit = M.MAV_SYS_STATUS_PREARM_CHECK

    def ready(m) -> bool:
        return m.get_type() == "SYS_STATUS" and (not m.onboard_control_sensors_present & bit
                                                 or bool(m.onboard_control_sensors_health & bit))
    try:
        s.wait_for(ready, timeout_s, "the pre-arm checks to pass")
    except SessionError as e:
        texts = [t for _, sev, t in s.state.statustexts if sev <= M.MAV_SEVERITY_WARNING]
        raise SessionError(f"{e}{f' (last warning: {texts[-1]})' if texts else ''}") from None


@app.command()
def disarm(
    force: Annotated[bool, typer.Option("--force", help="Disarm even in the air (PX4's 21196).")] = False,
) -> None:
    """Disarm the motors."""
    with vehicle() as s:
        command(s, M.MAV_CMD_COMPONENT_ARM_DISARM, [0, FORCE_MAGIC if force else 0, NAN, NAN, NAN, NAN, NAN],
                "disarm")
        say(f"vehicle {s.sysid}: disarmed")


def _home_amsl(s: Session) -> float:
    home = s.state.home_amsl_m()
    if home is None:
        with contextlib.suppress(SessionError):
            command(s, M.MAV_CMD_REQUEST_MESSAGE, [M.MAVLINK_MSG_ID_HOME_POSITION, NAN, NAN, NAN, NAN, NAN, NAN],
                    "request home position")
        with contextlib.suppress(SessionError):
            s.wait_for(lambda m: m.get_type() == "HOME_POSITION", 2.0, "HOME_POSITION")
        home = s.state.home_amsl_m()
    if home is None:
        raise VehicleFailure("takeoff: the vehicle has no home position yet (needed for --alt)")
    return home


@app.command()
def takeoff(
    alt: Annotated[float | None, typer.Option("--alt", help="Metres above home (default: MIS_TAKEOFF_ALT).")] = None,
    wait: Annotated[bool, typer.Option("--wait", help="Wait until the takeoff is complete.")] = False,
    wait_timeout: Annotated[float, typer.Option(help="Seconds --wait may take.")] = 120.0,
) -> None:
    """Take off (NAV_TAKEOFF)."""
    _finite("--alt", alt)
    if alt is not None and alt <= 0:
        fail(f"--alt must be above 0 m, got {alt:g}")
    with vehicle() as s:
        p7 = NAN if alt is None else _home_amsl(s) + alt
        command(s, M.MAV_CMD_NAV_TAKEOFF, [NAN, NAN, NAN, NAN, NAN, NAN, p7], "takeoff")
        if not wait:
            say(f"vehicle {s.sysid}: taking off")
            return
        takeoff_mode = (4, 2)

        def done(m) -> bool:
            return (m.get_type() == "HEARTBEAT" and s.state.px4_mode != takeoff_mode
                    and s.state.landed_state == M.MAV_LANDED_STATE_IN_AIR)
        s.wait_for(done, wait_timeout, "the takeoff to complete")
        pos = s.state.latest.get("LOCAL_POSITION_NED")
        where = "" if pos is None else f" at {-pos.z:.2f} m up (NED z {pos.z:+.3f})"
        say(f"vehicle {s.sysid}: takeoff complete{where}, mode {s.state.mode}")


def _wait_landed(s: Session, timeout_s: float) -> None:
    s.wait_for(lambda m: m.get_type() == "EXTENDED_SYS_STATE" and m.landed_state == M.MAV_LANDED_STATE_ON_GROUND,
               timeout_s, "the landing")


@app.command()
def land(
    wait: Annotated[bool, typer.Option("--wait", help="Wait until landed.")] = False,
    wait_timeout: Annotated[float, typer.Option(help="Seconds --wait may take.")] = 180.0,
) -> None:
    """Land where the vehicle is (NAV_LAND)."""
    with vehicle() as s:
        command(s, M.MAV_CMD_NAV_LAND, [NAN] * 7, "land")
        if wait:
            _wait_landed(s, wait_timeout)
            say(f"vehicle {s.sysid}: landed")
        else:
            say(f"vehicle {s.sysid}: landing")


@app.command()
def rtl(
    wait: Annotated[bool, typer.Option("--wait", help="Wait until landed at home.")] = False,
    wait_timeout: Annotated[float, typer.Option(help="Seconds --wait may take.")] = 300.0,
) -> None:
    """Return to launch and land (NAV_RETURN_TO_LAUNCH)."""
    with vehicle() as s:
        command(s, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, [NAN] * 7, "return")
        if wait:
            _wait_landed(s, wait_timeout)
            say(f"vehicle {s.sysid}: returned and landed")
        else:
            say(f"vehicle {s.sysid}: returning")


@app.command()
def hold() -> None:
    """Hold position (PX4 AUTO.LOITER, via DO_SET_MODE as MAVSDK does)."""
    with vehicle() as s:
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if s.state.armed else 0)
        command(s, M.MAV_CMD_DO_SET_MODE, [base, 4, 3, NAN, NAN, NAN, NAN], "hold")
        say(f"vehicle {s.sysid}: holding")


# -- end effector -----------------------------------------------------------------------------------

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


# -- missions ---------------------------------------------------------------------------------------

@mission_app.command("upload")
def mission_upload(path: Annotated[Path, typer.Argument(metavar="FILE.plan")]) -> None:
    """Upload a QGroundControl .plan (SimpleItems) as the vehicle's mission."""
    from gcs.plan import PlanError, read_plan, to_mission_items

    try:
        items = to_mission_items(read_plan(path))
    except PlanError as e:
        fail(str(e))
    with vehicle() as s, _progress("uploading") as show:
        t = MissionUpload(s.sysid, AUTOPILOT_COMPID, items=items)
        s.run(t, on_progress=lambda t: show(t.progress, f"{len(t.requested)}/{len(items)}"))
        say(f"vehicle {s.sysid}: mission of {len(items)} items uploaded from {path}")


@mission_app.command("download")
def mission_download(path: Annotated[Path, typer.Argument(metavar="FILE.plan")]) -> None:
    """Download the vehicle's mission into a QGroundControl .plan file."""
    from gcs.plan import PlanError, from_mission_items, write_plan

    if path.is_dir():
        fail(f"{path}: is a directory")
    if not path.parent.exists():
        fail(f"cannot write {path}: no such folder {path.parent}")
    with vehicle() as s, _progress("downloading") as show:
        t = MissionDownload(s.sysid, AUTOPILOT_COMPID)
        s.run(t, on_progress=lambda t: show(t.progress, f"{len(t.items)}/{t.count or '?'}"))
        home = s.state.latest.get("HOME_POSITION")
        planned = None if home is None else [home.latitude * 1e-7, home.longitude * 1e-7, home.altitude / 1000.0]
        try:
            write_plan(path, from_mission_items(t.items, planned))
        except PlanError as e:
            fail(str(e))
        say(f"vehicle {s.sysid}: mission of {len(t.items)} items written to {path}")


@mission_app.command("clear")
def mission_clear() -> None:
    """Delete the vehicle's mission (MISSION_CLEAR_ALL)."""
    with vehicle() as s:
        s.run(MissionClear(s.sysid, AUTOPILOT_COMPID))
        say(f"vehicle {s.sysid}: mission cleared")


@mission_app.command("start")
def mission_start(
    wait: Annotated[bool, typer.Option("--wait", help="Follow the mission until it is complete.")] = False,
    wait_timeout: Annotated[float | None, typer.Option(help="Seconds --wait may take (default: no limit).")] = None,
) -> None:
    """Start the mission from its first item (MAV_CMD_MISSION_START, as QGroundControl; arms if needed)."""
    with vehicle() as s:
        command(s, M.MAV_CMD_MISSION_START, [0, 0, 0, 0, 0, 0, 0], "mission start")
        say(f"vehicle {s.sysid}: mission started")
        if wait:
            _follow_mission(s, wait_timeout, started=True)


@mission_app.command("status")
def mission_status(
    once: Annotated[bool, typer.Option("--once", help="Print the state and return.")] = False,
    wait_timeout: Annotated[float | None, typer.Option(help="Give up after this many seconds.")] = None,
) -> None:
    """Mission progress (MISSION_CURRENT, MISSION_ITEM_REACHED) until the mission is complete."""
    with vehicle() as s:
        mc = s.wait_for(lambda m: m.get_type() == "MISSION_CURRENT", 5.0, "MISSION_CURRENT")
        state = getattr(mc, "mission_state", 0)
        total = 0 if mc.total == 65535 else mc.total
        say(f"vehicle {s.sysid}: mission item {mc.seq} of {total or 'none'}, {MISSION_STATES.get(state, state)}")
        if once or state == 1 or total == 0:
            return
        _follow_mission(s, wait_timeout)


def _follow_mission(s: Session, timeout_s: float | None, started: bool = False) -> None:
    seen: dict = {"total": 0, "current": -1, "reached": -1, "active": not started}

    def on(m) -> None:
        t = m.get_type()
        if t == "MISSION_CURRENT":
            seen["total"] = 0 if m.total == 65535 else m.total
            seen["state"] = getattr(m, "mission_state", 0)
            if seen["state"] in (0, 3):  # 0: a vehicle that does not report mission_state
                seen["active"] = True
            if m.seq != seen["current"]:
                seen["current"] = m.seq
        elif t == "MISSION_ITEM_REACHED":
            if m.seq != seen["reached"]:
                seen["reached"] = m.seq
                if not progress_on_tty:
                    say(f"mission item {m.seq} reached")

    def complete(m) -> bool:
        total = seen["total"]
        if not seen["active"] or not total:
            return False
        state = seen.get("state", 0)
        return state == 5 or (state == 0 and seen["reached"] >= total - 1)

    from rich.console import Console

    progress_on_tty = Console(stderr=True).is_terminal
    with _progress("mission") as show:
        def both(m) -> None:
            on(m)
            total = seen["total"] or 1
            show(min(1.0, (seen["reached"] + 1) / total), f"item {max(seen['current'], 0)}/{seen['total']}")
        try:
            s.wait_for(complete, math.inf if timeout_s is None else timeout_s, "the mission to complete",
                       on_message=both)
        except KeyboardInterrupt:
            note(f"{PROG}: stopped following the mission (it goes on)")
            return
    say(f"vehicle {s.sysid}: mission complete ({seen['total']} items)")


# -- parameters -------------------------------------------------------------------------------------

def _bytewise(s: Session) -> bool:
    hb = s.state.heartbeat
    return hb is None or hb.autopilot != M.MAV_AUTOPILOT_ARDUPILOTMEGA


def _list_params(s: Session) -> list[Param]:
    with _progress("parameters") as show:
        t = ParamList(s.sysid, AUTOPILOT_COMPID, bytewise=_bytewise(s))
        s.run(t, on_progress=lambda t: show(t.progress, f"{len(t.params)}/{t.count or '?'}"))
    return t.sorted()


@params_app.command("list")
def params_list(pattern: Annotated[str | None, typer.Argument(help="Only names matching this glob, e.g. "
                                                                   "'MPC_*'.")] = None) -> None:
    """All parameters: name, value, MAVLink type."""
    with vehicle() as s:
        ps = _list_params(s)
        shown = [p for p in ps if pattern is None or fnmatch.fnmatchcase(p.name, pattern)]
        if pattern is not None and not shown:
            fail(f"no parameter matches {pattern!r} ({len(ps)} parameters)")
        width = max((len(p.name) for p in shown), default=0)
        for p in shown:
            say(f"{p.name:<{width}}  {value_text(p):>12}  {TYPE_NAMES.get(p.ptype, p.ptype)}")


@params_app.command("get")
def params_get(name: Annotated[str, typer.Argument(help="Parameter name.")]) -> None:
    """One parameter's value."""
    _check_name(name)
    with vehicle() as s:
        t = s.run(ParamRead(s.sysid, AUTOPILOT_COMPID, name=name, bytewise=_bytewise(s)))
        say(f"{format_param(t.param)}  ({TYPE_NAMES.get(t.param.ptype, t.param.ptype)})")


def _check_name(name: str) -> None:
    if not name or len(name) > 16 or not name.isascii() or any(c.isspace() for c in name):
        fail(f"bad parameter name {name!r}: 1 to 16 ASCII characters, no spaces")


def _parse_value(text: str, ptype: int, name: str) -> float | int:
    if ptype == M.MAV_PARAM_TYPE_REAL32:
        try:
            v = float(text)
        except ValueError:
            fail(f"{name} is a REAL32: {text!r} is not a number")
        if not math.isfinite(v):
            fail(f"{name}: {text!r} is not a finite number")
        return v
    rng = int_range(ptype)
    if rng is None:
        fail(f"{name}: parameter type {TYPE_NAMES.get(ptype, ptype)} is not supported")
    try:
        f = float(text)
        if not f.is_integer():
            raise ValueError
        v = int(f)
    except (ValueError, OverflowError):
        fail(f"{name} is an {TYPE_NAMES[ptype]}: {text!r} is not an integer")
    if not rng[0] <= v <= rng[1]:
        fail(f"{name} is an {TYPE_NAMES[ptype]}: {v} outside {rng[0]}..{rng[1]}")
    return v


@params_app.command("set")
def params_set(
    name: Annotated[str, typer.Argument(help="Parameter name.")],
    value: Annotated[str, typer.Argument(help="New value.")],
) -> None:
    """Set one parameter (its type is read from the vehicle first)."""
    _check_name(name)
    with vehicle() as s:
        bw = _bytewise(s)
        old = s.run(ParamRead(s.sysid, AUTOPILOT_COMPID, name=name, bytewise=bw)).param
        new_value = _parse_value(value, old.ptype, name)
        t = s.run(ParamSet(s.sysid, AUTOPILOT_COMPID, name=name, value=new_value, ptype=old.ptype, bytewise=bw))
        say(f"{format_param(t.param)}  (was {value_text(old)})")


@params_app.command("save")
def params_save(path: Annotated[Path, typer.Argument(metavar="FILE.params")]) -> None:
    """Write every parameter to a QGroundControl .params file."""
    if path.is_dir():
        fail(f"{path}: is a directory")
    if not path.parent.exists():
        fail(f"cannot write {path}: no such folder {path.parent}")
    with vehicle() as s:
        ps = _list_params(s)
        try:
            path.write_text(format_params(ps, s.sysid, AUTOPILOT_COMPID), encoding="utf-8")
        except OSError as e:
            fail(f"cannot write {path}: {e.strerror or e}")
        say(f"vehicle {s.sysid}: {len(ps)} parameters written to {path}")


def format_params(params: list[Param], sysid: int, compid: int) -> str:
    """QGroundControl's .params text (as autopilot.mavlink.param_service.format_params_file writes it, for
    any parameter set rather than the autopilot's own store)."""
    lines = [f"# Onboard parameters for Vehicle {sysid}", "#", f"# Written by {PROG}", "#",
             "# Vehicle-Id Component-Id Name Value Type"]
    for p in params:
        lines.append(f"{sysid}\t{compid}\t{p.name}\t{value_text(p)}\t{p.ptype}")
    return "\n".join(lines) + "\n"


@params_app.command("load")
def params_load(path: Annotated[Path, typer.Argument(metavar="FILE.params")]) -> None:
    """Set the parameters of a QGroundControl .params file (only those that differ)."""
    from autopilot.mavlink.param_service import parse_params_file

    try:
        text = path.read_text(encoding="utf-8")
    except IsADirectoryError:
        fail(f"{path}: is a directory, not a .params file")
    except (OSError, UnicodeDecodeError) as e:
        fail(f"cannot read {path}: {getattr(e, 'strerror', None) or e}")
    try:
        rows = parse_params_file(text)
    except ValueError as e:
        fail(f"{path}: {e}")
    if not rows:
        fail(f"{path}: no parameters in the file")
    with vehicle() as s:
        bw = _bytewise(s)
        current = {p.name: p for p in _list_params(s)}
        changed, same, failed = 0, 0, []
        for name, value, ptype in rows:
            old = current.get(name)
            if old is None:
                failed.append(f"{name}: the vehicle has no such parameter")
                continue
            if old.ptype != ptype:
                failed.append(f"{name}: type {TYPE_NAMES.get(ptype, ptype)} in the file, the vehicle's is "
                              f"{TYPE_NAMES.get(old.ptype, old.ptype)}")
                continue
            t = ParamSet(s.sysid, AUTOPILOT_COMPID, name=name, value=value, ptype=ptype, bytewise=bw)
            if t.matches(old):
                same += 1
                continue
            try:
                s.run(t)
                changed += 1
            except SessionError as e:
                failed.append(str(e))
        say(f"vehicle {s.sysid}: {changed} parameters set, {same} already equal, {len(failed)} failed ({path})")
        for f in failed:
            note(f"  {f}")
        if failed:
            raise VehicleFailure(f"{len(failed)} of {len(rows)} parameters not set: {failed[0]}")


# -- logs -------------------------------------------------------------------------------------------

@log_app.command("record")
def log_record(
    out: Annotated[Path, typer.Argument(metavar="OUT.tlog")],
    duration: Annotated[float | None, typer.Option(help="Stop after S seconds (default: Ctrl-C).")] = None,
    rate: Annotated[float, typer.Option(help="Ask for END_EFFECTOR_STATE, ARM_JOINT_STATE, LOCAL_POSITION_NED "
                                             "and ATTITUDE at this rate, Hz of vehicle time (0: leave the "
                                             "vehicle's rates); reset to the defaults at the end.")] = 20.0,
) -> None:
    """Record the link (both directions) into a telemetry log, until Ctrl-C or --duration.

    Every frame the dialect (common.xml + aerial_manipulation) can check is written, received and sent;
    frames with a bad CRC or an unknown message id are not.
    """
    _finite("--duration", duration)
    _finite("--rate", rate)
    if duration is not None and duration <= 0:
        fail(f"--duration must be positive, got {duration:g}")
    if rate < 0:
        fail(f"--rate must not be negative, got {rate:g}")
    if out.is_dir():
        fail(f"{out}: is a directory")
    if not out.parent.exists():
        fail(f"cannot write {out}: no such folder {out.parent}")
    stop = {"flag": False}

    def on_term(signum, frame):
        stop["flag"] = True

    old_term = signal.signal(signal.SIGTERM, on_term)
    t0 = time.monotonic()
    try:
        with vehicle(out) as s:
            if rate > 0:
                _set_rates(s, 1e6 / rate)
            note(f"{PROG}: recording vehicle {s.sysid} on {s.url} into {out}"
                 + (f" for {duration:g} s" if duration else " (Ctrl-C stops)"))
            try:
                s.listen(None if duration is None else max(0.0, duration - (time.monotonic() - t0)),
                         should_stop=lambda: stop["flag"])
            except KeyboardInterrupt:
                pass
            if rate > 0:
                with contextlib.suppress(SessionError, KeyboardInterrupt):
                    _set_rates(s, 0)
            w = s.tlog
            say(f"{out}: {w.records} frames ({w.records - w.sent} received, {w.sent} sent) in "
                f"{time.monotonic() - t0:.1f} s")
    finally:
        signal.signal(signal.SIGTERM, old_term)


def _set_rates(s: Session, interval_us: float) -> None:
    for mid in RECORD_STREAMS:
        try:
            command(s, M.MAV_CMD_SET_MESSAGE_INTERVAL, [mid, interval_us, NAN, NAN, NAN, NAN, 0],
                    f"set message interval {mid}")
        except SessionError as e:
            note(f"{PROG}: warning: {e}")


def _load(log: Path):
    from gcs.flightlog import LogError, load_record

    try:
        return load_record(log, _opts.sysid)
    except LogError as e:
        fail(str(e))


@log_app.command("plot")
def log_plot(
    log: Annotated[Path, typer.Argument(metavar="LOG", help="A .tlog, an amv-sim output folder or its "
                                                            "timeseries.csv.")],
    out: Annotated[Path, typer.Option("--out", help="Folder for the figures (created if missing).")],
    title: Annotated[str | None, typer.Option(help="Figure title (default: the log's name).")] = None,
) -> None:
    """The paper's Figures 4-11 (and the overview page) from any flight's log."""
    from gcs.flightlog import final_error
    from gcs.plots import write_paper_figures

    rec, source = _load(log)
    if out.exists() and not out.is_dir():
        fail(f"--out {out}: exists and is not a folder")
    try:
        figs = write_paper_figures(rec, out, title=title or log.name)
    except (OSError, ValueError) as e:
        fail(f"cannot draw the figures into {out}: {e}")
    n = len(rec["time_s"])
    span = float(rec["time_s"][-1] - rec["time_s"][0]) if n else 0.0
    say(f"{source}: {n} samples over {span:.1f} s; {len(figs.written)} figures written to {out}")
    if figs.skipped:
        say(f"skipped (no data): {', '.join(figs.skipped)}")
    fe = final_error(rec)
    if fe is not None:
        say(f"final end-effector position error {fe[0] * 1000:.3f} mm (mean of the last {FINAL_WINDOW_S:g} s "
            f"of the end-effector task: {fe[1] * 1000:.3f} mm)")


@log_app.command("export")
def log_export(
    log: Annotated[Path, typer.Argument(metavar="LOG", help="A .tlog, an amv-sim output folder or its "
                                                            "timeseries.csv.")],
    csv: Annotated[Path, typer.Option("--csv", help="Output CSV file.")],
) -> None:
    """The flight record of a log as CSV (the columns the figures use)."""
    from gcs.plots import save_timeseries_csv

    rec, source = _load(log)
    if csv.is_dir():
        fail(f"--csv {csv}: is a directory")
    try:
        save_timeseries_csv(rec, csv)
    except (OSError, ValueError) as e:
        fail(f"cannot write {csv}: {getattr(e, 'strerror', None) or e}")
    say(f"{source}: {len(rec['time_s'])} rows x {len(rec)} columns written to {csv}")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv:
        argv = ["--help"]
    return run_app(app, PROG, argv)


if __name__ == "__main__":
    sys.exit(main())
