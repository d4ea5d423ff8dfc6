"""`amv-gcs`: a command-line ground station for the aerial manipulator (or any PX4-style vehicle).

    amv-gcs [--connect URL] [--sysid N] [--timeout S] [--key-file KEY] COMMAND ...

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
    signing setup [--new-key-file NEW] | remove | status
                                          MAVLink 2 signing (SETUP_SIGNING, as PX4): install the --key-file key
                                          (created if missing) or rotate to NEW, remove it, or show whether the
                                          vehicle signs with it and how many frames it rejected

The connection is that of any ground station: by default it listens on UDP 14550 (where PX4 and this
stack send their GCS link), ``udpin://0.0.0.0:14550``; ``udpin:HOST:PORT`` (mavutil style),
``udpout://HOST:PORT`` and ``tcp://HOST:PORT`` work too. With several vehicles on one port, ``--sysid``
picks one (otherwise the first autopilot heard). Commands go out from sysid 255 / compid 190 (as
QGroundControl's), with a GCS HEARTBEAT at 1 Hz while connected. With ``--key-file`` (or
``AMV_GCS_KEY_FILE``) every frame sent is signed and every frame received must be signed with that key
(PX4's unsigned allowlist excepted); the key is never printed.

Exit codes: 0 success; 1 the vehicle refused or did not finish (command denied, no COMMAND_ACK, mission
or parameter rejected, a --wait that timed out, the link lost); 2 a usage problem (bad arguments, a
file that cannot be read or written, no vehicle within --timeout, a busy port); 130 interrupted.
Every failure is one line on stderr.
"""

from __future__ import annotations

import sys

from clitools import run_app

from gcs.cli import flight  # noqa: F401  (registers the vehicle commands on `app`)
from gcs.cli.common import PROG, app
from gcs.cli.ee import ee_app
from gcs.cli.log import log_app
from gcs.cli.mission import mission_app
from gcs.cli.params import params_app
from gcs.cli.signing import signing_app

app.add_typer(ee_app, name="ee")
app.add_typer(mission_app, name="mission")
app.add_typer(params_app, name="params")
app.add_typer(log_app, name="log")
app.add_typer(signing_app, name="signing")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv:
        argv = ["--help"]
    return run_app(app, PROG, argv)

