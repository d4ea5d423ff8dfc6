"""`amv-gcs mission`: QGroundControl .plan files to and from the vehicle, start, clear, progress."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer

from clitools import fail
from gcs.cli.common import PROG, M, _progress, command, note, say, vehicle
from gcs.protocol import AUTOPILOT_COMPID, MissionClear, MissionDownload, MissionUpload
from gcs.session import Session
from gcs.state import MISSION_STATES

mission_app = typer.Typer(help="Missions (QGroundControl .plan files).")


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
