"""Command-line plumbing shared by every `amv-*` program (no flight logic here).

`run_app` runs a typer app so that every user error is one line on stderr and exit code 2 (no
usage panel, no traceback), the way a ground-station user scripting these tools expects.
"""

from __future__ import annotations

import os
import sys

import typer
from typer.exceptions import TyperException


class UserError(Exception):
    """A bad argument or an unusable resource: reported as one line, exit code 2."""

    exit_code = 2


def fail(message: str) -> None:
    raise UserError(message)


def parse_param_sets(items: list[str]) -> dict[str, float]:
    """`--set NAME=VALUE` options as {NAME: value}; a malformed item is a one-line UserError."""
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep:
            fail(f"--set expects NAME=VALUE, got {item!r}")
        try:
            out[name.strip().upper()] = float(value)
        except ValueError:
            fail(f"--set {name}: {value!r} is not a number")
    return out


def run_app(app: typer.Typer, prog: str, argv: list[str] | None = None) -> int:
    try:
        rv = app(args=argv, prog_name=prog, standalone_mode=False)
    except UserError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return e.exit_code
    except typer.Exit as e:
        return int(getattr(e, "exit_code", 0) or 0)
    except typer.Abort:
        print(f"{prog}: aborted", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except TyperException as e:  # usage errors: bad option, bad value, unknown command
        fmt = getattr(e, "format_message", None)
        msg = fmt() if callable(fmt) else str(e)
        print(f"{prog}: error: {' '.join(str(msg).split())}", file=sys.stderr)
        return int(getattr(e, "exit_code", 2) or 2)
    return int(rv) if isinstance(rv, int) else 0


def usable_cpus() -> set[int]:
    """The CPUs this process may run on (its affinity mask; every CPU where there is none)."""
    try:
        return set(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return set(range(os.cpu_count() or 1))


def check_cpu(cpu: int | None) -> None:
    """`--cpu N` names a CPU this process may use (a one-line UserError if not); None passes."""
    if cpu is None:
        return
    allowed = usable_cpus()
    if cpu not in allowed:
        fail(f"--cpu {cpu}: not a CPU this process may use (usable: {', '.join(map(str, sorted(allowed)))})")


def pin_to_cpu(cpu: int | None) -> None:
    """`--cpu N`: run this process on CPU N only (a one-line UserError if it cannot)."""
    check_cpu(cpu)
    if cpu is None:
        return
    try:
        os.sched_setaffinity(0, {cpu})
    except (AttributeError, OSError) as e:
        fail(f"--cpu {cpu}: cannot pin the process ({e})")
