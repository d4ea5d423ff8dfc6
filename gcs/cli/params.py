"""`amv-gcs params`: list, get, set, and QGroundControl .params files."""

from __future__ import annotations

import fnmatch
import math
from pathlib import Path
from typing import Annotated

import typer

from clitools import fail
from gcs.cli.common import PROG, M, VehicleFailure, _progress, note, say, vehicle
from gcs.protocol import (AUTOPILOT_COMPID, TYPE_NAMES, Param, ParamList, ParamRead, ParamSet, format_param,
                          int_range, value_text)
from gcs.session import Session, SessionError

params_app = typer.Typer(help="Parameters (QGroundControl .params files).")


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
