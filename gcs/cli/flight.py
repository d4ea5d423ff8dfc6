"""Vehicle commands: status, arm, disarm, takeoff, land, rtl, hold."""

from __future__ import annotations

import contextlib
import time
from typing import Annotated

import typer

from clitools import fail
from gcs.cli.common import FORCE_MAGIC, NAN, M, VehicleFailure, _finite, app, command, say, vehicle
from gcs.session import Session, SessionError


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
