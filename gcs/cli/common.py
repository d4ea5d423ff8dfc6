"""The plumbing every `amv-gcs` command group shares: the typer app and its global options, the
session context (`vehicle()`), one-line output helpers, progress bars and the command helper."""

from __future__ import annotations

import contextlib
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Iterator

import typer

from clitools import UserError, fail
from mavlink_dialect import mavlink

from gcs.links import LinkError, parse_url
from gcs.protocol import AUTOPILOT_COMPID, CommandTransaction
from gcs.session import NoVehicle, Session, SessionError

M = mavlink
PROG = "amv-gcs"
DEFAULT_URL = "udpin://0.0.0.0:14550"
FORCE_MAGIC = 21196
NAN = math.nan


class VehicleFailure(UserError):
    """The vehicle refused or did not complete: exit code 1."""

    exit_code = 1


app = typer.Typer(add_completion=False, pretty_exceptions_enable=False,
                  help="Command-line ground station (MAVLink, PX4 conventions) for the aerial manipulator.")


@dataclass
class Options:
    connect: str
    sysid: int | None
    timeout: float
    key_file: Path | None = None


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
    key_file: Annotated[Path | None, typer.Option("--key-file", envvar="AMV_GCS_KEY_FILE",
                                                  help="MAVLink 2 signing key file: sign everything sent, accept "
                                                       "only frames signed with it (never printed).")] = None,
) -> None:
    if not (math.isfinite(timeout) and timeout > 0):
        fail(f"--timeout must be a positive number of seconds, got {timeout:g}")
    _opts.connect, _opts.sysid, _opts.timeout, _opts.key_file = connect, sysid, timeout, key_file


def signing_key() -> bytes | None:
    """The --key-file key (None without the option); a bad file is a one-line error."""
    from gcs.keys import KeyFileError, load_key

    if _opts.key_file is None:
        return None
    try:
        return load_key(_opts.key_file)
    except KeyFileError as e:
        fail(str(e))


# -- plumbing ---------------------------------------------------------------------------------------

def say(text: str) -> None:
    print(text, flush=True)


def note(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


_FROM_OPTIONS = object()


@contextlib.contextmanager
def vehicle(tlog_path: Path | None = None, key=_FROM_OPTIONS, strict: bool = True) -> Iterator[Session]:
    """A session connected to the vehicle (signing with ``key``, by default the --key-file one); failures
    become one-line errors."""
    from gcs.tlog import TlogError, TlogWriter

    if key is _FROM_OPTIONS:
        key = signing_key()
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
        session = Session.open(url, sysid=_opts.sysid, tlog=writer, key=key, strict=strict)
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
