"""`amv-gcs` against a tiny fake vehicle (tests/gcs/gcs_fake_vehicle.py): every failure mode is one line
on stderr with its exit code (2 usage / files / no vehicle, 1 the vehicle refused or did not answer),
and the commands work end to end over UDP."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from autopilot.mavlink.param_service import parse_params_file
from gcs.cli import main
from gcs.links import LinkError, parse_url
from gcs.plan import read_plan, to_mission_items
from gcs_fake_vehicle import FakeVehicle, free_udp_port
from mavlink_dialect import mavlink as M

REPO = Path(__file__).resolve().parents[2]
PAPER_PLAN = REPO / "missions" / "paper_reach.plan"


def run(capsys, *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    c = capsys.readouterr()
    return rc, c.out, c.err


def one_line(err: str) -> str:
    assert err.endswith("\n") and err.count("\n") == 1, repr(err)
    assert err.startswith("amv-gcs: error: "), err
    return err.removeprefix("amv-gcs: error: ").strip()


@pytest.fixture
def port() -> int:
    return free_udp_port()


def conn(port: int) -> list[str]:
    return ["--connect", f"udpin:127.0.0.1:{port}", "--timeout", "2"]


# -- no vehicle, bad arguments, bad files -----------------------------------------------------------------

def test_no_vehicle_within_timeout_as_a_program(port):
    p = subprocess.run([sys.executable, "-m", "gcs.cli", "--connect", f"udpin:127.0.0.1:{port}", "--timeout", "1",
                        "arm"], capture_output=True, text=True, timeout=30, cwd=REPO)
    assert p.returncode == 2 and p.stdout == ""
    assert one_line(p.stderr) == f"no vehicle on udpin:127.0.0.1:{port} within 1 s"


def test_no_vehicle_with_that_sysid_names_the_ones_heard(port, capsys):
    with FakeVehicle(port, sysid=3):
        rc, out, err = run(capsys, "--connect", f"udpin://127.0.0.1:{port}", "--sysid", "4", "--timeout", "1",
                           "status")
    assert rc == 2 and one_line(err) == f"no vehicle with sysid 4 on udpin://127.0.0.1:{port} within 1 s (heard 3)"


@pytest.mark.parametrize("argv,message", [
    (["--connect", "serial:/dev/ttyUSB0:57600", "arm"], "bad connection URL 'serial:/dev/ttyUSB0:57600'"),
    (["--connect", "udpin://0.0.0.0:99999", "arm"], "port 99999 out of range"),
    (["--connect", "udpin:0.0.0.0", "arm"], "no port"),
    (["--sysid", "0", "arm"], "Invalid value for '--sysid'"),
    (["--timeout", "0", "arm"], "--timeout must be a positive number"),
    (["ee", "goto", "1", "2"], "Missing argument 'Z'"),
    (["ee", "goto", "1", "north", "-1"], "Invalid value for 'Y'"),
    (["ee", "goto", "nan", "0", "-1"], "X must be a finite number"),
    (["ee", "goto", "1", "0", "-1", "--frame", "body"], "Invalid value for '--frame'"),
    (["ee", "goto", "100", "0", "3", "--frame", "global"], "X is a latitude (-90..90)"),
    (["ee", "goto", "1", "0", "-1", "--accept", "-1"], "--accept and --hold must not be negative"),
    (["takeoff", "--alt", "-2"], "--alt must be above 0 m"),
    (["params", "get", "A_NAME_LONGER_THAN_16"], "bad parameter name"),
    (["log", "record", "x.tlog", "--duration", "-1"], "--duration must be positive"),
    (["log", "plot", "x.tlog"], "Missing option '--out'"),
    (["mission", "fly"], "No such command 'fly'"),
    (["frobnicate"], "No such command 'frobnicate'"),
    (["ee"], "Missing command"),
])
def test_bad_arguments_exit_2_with_one_line(capsys, argv, message):
    rc, out, err = run(capsys, *argv)
    assert rc == 2 and message in one_line(err)


def test_negative_coordinates_are_not_options():
    # `ee goto 0.7 -0.5 -1.38`: typer would take -0.5 for an option without ignore_unknown_options
    p = subprocess.run([sys.executable, "-m", "gcs.cli", "--connect", "udpin:127.0.0.1:1", "--timeout", "0.2",
                        "ee", "goto", "0.7", "-0.5", "-1.38", "--yaw", "-10"], capture_output=True, text=True,
                       timeout=30, cwd=REPO)
    assert p.returncode == 2 and "no vehicle" in p.stderr  # parsed fine; only the vehicle is missing


def test_bad_files_fail_before_connecting(tmp_path, capsys):
    bad = tmp_path / "bad.plan"
    bad.write_text('{"fileType": "Plan", "mission": {"version": 2, "items": [{"type": "ComplexItem"}]}}')
    cases = [
        (["mission", "upload", str(tmp_path / "none.plan")], "cannot read"),
        (["mission", "upload", str(bad)], "item 1: ComplexItem (?) not supported"),
        (["mission", "download", str(tmp_path / "no" / "such" / "dir.plan")], "no such folder"),
        (["params", "load", str(tmp_path / "none.params")], "cannot read"),
        (["params", "save", str(tmp_path)], "is a directory"),
        (["log", "record", str(tmp_path / "no" / "x.tlog")], "no such folder"),
    ]
    (tmp_path / "bad.params").write_text("1\t1\tMPC_XY_CRUISE\tfast\t9\n")
    cases.append((["params", "load", str(tmp_path / "bad.params")], "bad value 'fast' for type REAL32"))
    for argv, message in cases:
        rc, out, err = run(capsys, "--connect", "udpin:127.0.0.1:1", "--timeout", "5", *argv)
        assert rc == 2 and message in one_line(err), (argv, err)


def test_busy_port_is_one_line(port, capsys):
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", port))
        rc, out, err = run(capsys, *conn(port), "status")
    assert rc == 2 and f"cannot listen on 127.0.0.1:{port}" in one_line(err)


def test_url_forms():
    for text, kind, host, p in [("udpin://0.0.0.0:14550", "udpin", "0.0.0.0", 14550),
                                ("udpin:0.0.0.0:14550", "udpin", "0.0.0.0", 14550),
                                ("udp://:14540", "udpin", "0.0.0.0", 14540),
                                ("udpout://127.0.0.1:14580", "udpout", "127.0.0.1", 14580),
                                ("tcp:localhost:5760", "tcp", "localhost", 5760)]:
        u = parse_url(text)
        assert (u.kind, u.host, u.port) == (kind, host, p)
    with pytest.raises(LinkError):
        parse_url("udpout://:14550")


# -- commands: denied, unanswered, accepted ---------------------------------------------------------------

@pytest.mark.parametrize("order", ["after", "before"])
def test_command_denied_prints_the_result_and_the_reason(port, capsys, order):
    policy = {M.MAV_CMD_COMPONENT_ARM_DISARM: ("deny", "Arming denied: no GPS fix", order)}
    with FakeVehicle(port, sysid=5, policy=policy):
        rc, out, err = run(capsys, *conn(port), "arm")
    assert rc == 1 and out == ""
    assert one_line(err) == "arm: command denied: MAV_RESULT_DENIED (Arming denied: no GPS fix)"


def test_command_denied_without_a_reason(port, capsys):
    with FakeVehicle(port, policy={M.MAV_CMD_NAV_TAKEOFF: ("deny",)}):
        rc, out, err = run(capsys, *conn(port), "takeoff")
    assert rc == 1 and one_line(err) == "takeoff: command denied: MAV_RESULT_DENIED"


def test_unanswered_command_is_resent_3_times_then_fails(port, capsys):
    with FakeVehicle(port, sysid=6, policy={M.MAV_CMD_NAV_LAND: ("silent",)}) as v:
        rc, out, err = run(capsys, *conn(port), "land")
        sent = [m for m in v.of_type("COMMAND_LONG") if m.command == M.MAV_CMD_NAV_LAND]
    assert rc == 1 and one_line(err) == "land: no COMMAND_ACK from vehicle 6 after 4 attempts (2 s)"
    assert [m.confirmation for m in sent] == [0, 1, 2, 3]


def test_commands_come_from_255_190_with_a_gcs_heartbeat(port, capsys):
    with FakeVehicle(port, sysid=5, policy={M.MAV_CMD_NAV_TAKEOFF: ("in_progress",)}) as v:
        assert run(capsys, *conn(port), "arm")[0] == 0
        rc, out, err = run(capsys, *conn(port), "takeoff")  # IN_PROGRESS then ACCEPTED 0.7 s later
        assert rc == 0 and out == "vehicle 5: taking off\n"
        rc, out, err = run(capsys, *conn(port), "hold")
        time.sleep(0.1)
        msgs = list(v.received)
    assert rc == 0
    hb = [m for m in msgs if m.get_type() == "HEARTBEAT"]
    assert hb and all((m.get_srcSystem(), m.get_srcComponent(), m.type, m.autopilot) == (255, 190, 6, 8) for m in hb)
    cmds = [m for m in msgs if m.get_type() == "COMMAND_LONG"]
    assert [m.command for m in cmds] == [400, 22, 176]
    assert all((m.get_srcSystem(), m.get_srcComponent(), m.target_system, m.target_component) == (255, 190, 5, 1)
               for m in cmds)
    assert (cmds[2].param1, cmds[2].param2, cmds[2].param3) == (129, 4, 3)  # armed, AUTO.LOITER


def test_sysid_picks_one_of_two_vehicles_on_the_port(port, capsys):
    with FakeVehicle(port, sysid=3) as a, FakeVehicle(port, sysid=5) as b:
        rc, out, err = run(capsys, *conn(port), "--sysid", "5", "arm")
        time.sleep(0.1)
        assert rc == 0 and out == "vehicle 5: armed\n"
        assert a.of_type("COMMAND_LONG") == [] and len(b.of_type("COMMAND_LONG")) == 1


def test_udpout_talks_first(capsys):
    with FakeVehicle(None, sysid=2) as v:
        rc, out, err = run(capsys, "--connect", f"udpout://127.0.0.1:{v.port}", "--timeout", "2", "arm")
    assert rc == 0 and out == "vehicle 2: armed\n"


def test_status_snapshot(port, capsys):
    with FakeVehicle(port, sysid=5):
        rc, out, err = run(capsys, *conn(port), "status")
    assert rc == 0
    for text in ("vehicle 5 on udpin:127.0.0.1", "Hold (AUTO.LOITER)", "disarmed", "on ground", "16.80 V",
                 "87 %", "+0.100 -0.200 -0.050 m", "+0.3000 +0.0000 -0.1000 m", "q1 +5.73 deg  q2 -11.46 deg",
                 "tau1 +0.050 N m", "no mission"):
        assert text in out, text


def test_ee_goto_wait_reports_the_error_and_times_out_clearly(port, capsys):
    with FakeVehicle(port, ee_error_m=0.0015) as v:
        rc, out, err = run(capsys, *conn(port), "ee", "goto", "0.77587", "-0.5", "-1.3816", "--yaw", "0",
                           "--pitch", "0", "--accept", "0.002", "--hold", "0.5", "--wait")
        assert rc == 0, err
        assert "target +0.7759 -0.5000 -1.3816" in out
        assert "position error 1.500 mm (mean of the last 0.5 s: 1.500 mm)" in out
        (cmd,) = v.of_type("COMMAND_LONG")
        assert (cmd.command, cmd.param1, cmd.param2, cmd.param3, cmd.param4) == (45080, 0.5, pytest.approx(0.002), 0, 0)
        assert (cmd.param5, cmd.param6, cmd.param7) == pytest.approx((0.77587, -0.5, -1.3816))
        rc, out, err = run(capsys, *conn(port), "ee", "goto", "0.5", "0", "-1", "--accept", "0.001", "--wait",
                           "--wait-timeout", "0.6")
    assert rc == 1
    assert one_line(err) == ("timed out after 0.6 s waiting for the end effector within 1 mm "
                             "(last position error 1.500 mm)")


# -- missions and parameters through the fake vehicle's MissionServer / ParamService ------------------------

def test_mission_upload_download_clear(port, tmp_path, capsys):
    with FakeVehicle(port, sysid=5) as v:
        rc, out, err = run(capsys, *conn(port), "mission", "upload", str(PAPER_PLAN))
        assert rc == 0 and out == f"vehicle 5: mission of 3 items uploaded from {PAPER_PLAN}\n"
        sent = to_mission_items(read_plan(PAPER_PLAN))
        assert [(i.command, i.frame, i.x, i.y) for i in v.missions.items(0)] == \
            [(i.command, i.frame, i.x, i.y) for i in sent]
        rc, out, err = run(capsys, *conn(port), "mission", "download", str(tmp_path / "back.plan"))
        assert rc == 0 and "3 items written" in out
        back = read_plan(tmp_path / "back.plan")
        assert [(i.command, i.frame) for i in back.items] == [(22, 3), (45080, 1), (21, 3)]
        assert back.items[1].params[4:] == pytest.approx([0.7759, -0.5, -1.3816])  # x, y: 1e-4 m steps
        rc, out, err = run(capsys, *conn(port), "mission", "status", "--once")
        assert rc == 0 and "mission item 0 of 3" in out
        rc, out, err = run(capsys, *conn(port), "mission", "clear")
        assert rc == 0 and v.missions.items(0) == []


def test_params_get_set_save_load(port, tmp_path, capsys):
    with FakeVehicle(port, sysid=5) as v:
        rc, out, err = run(capsys, *conn(port), "params", "get", "MIS_TAKEOFF_ALT")
        assert rc == 0 and out == "MIS_TAKEOFF_ALT = 2  (REAL32)\n"
        rc, out, err = run(capsys, *conn(port), "params", "set", "MIS_TAKEOFF_ALT", "2.5")
        assert rc == 0 and out == "MIS_TAKEOFF_ALT = 2.5  (was 2)\n" and v.params.store.get("MIS_TAKEOFF_ALT") == 2.5
        rc, out, err = run(capsys, *conn(port), "params", "set", "MIS_TAKEOFF_ALT", "100")
        assert rc == 1 and one_line(err).startswith(
            "parameter MIS_TAKEOFF_ALT: value out of range (param MIS_TAKEOFF_ALT: 100 outside [0.3, 20]")
        rc, out, err = run(capsys, *conn(port), "params", "get", "NO_SUCH")
        assert rc == 1 and one_line(err) == "parameter NO_SUCH: does not exist"
        rc, out, err = run(capsys, *conn(port), "params", "set", "COM_OBL_RC_ACT", "1.5")
        assert rc == 2 and one_line(err) == "COM_OBL_RC_ACT is an INT32: '1.5' is not an integer"
        rc, out, err = run(capsys, *conn(port), "params", "list", "MIS_*")
        assert rc == 0 and out.split() == ["MIS_TAKEOFF_ALT", "2.5", "REAL32"]
        path = tmp_path / "v.params"
        rc, out, err = run(capsys, *conn(port), "params", "save", str(path))
        n = len(list(v.params.store.items()))
        assert rc == 0 and f"{n} parameters written" in out
        rows = parse_params_file(path.read_text())  # the QGC format the autopilot reads
        assert len(rows) == n and ("MIS_TAKEOFF_ALT", 2.5, 9) in rows
        text = path.read_text().replace("\tMIS_TAKEOFF_ALT\t2.5\t", "\tMIS_TAKEOFF_ALT\t3\t")
        path.write_text(text + "5\t1\tNOT_A_PARAM\t1\t6\n")
        rc, out, err = run(capsys, *conn(port), "params", "load", str(path))
        assert v.params.store.get("MIS_TAKEOFF_ALT") == 3.0
    assert rc == 1 and f"1 parameters set, {n - 1} already equal, 1 failed" in out
    assert err.splitlines()[-1] == (f"amv-gcs: error: 1 of {n + 1} parameters not set: NOT_A_PARAM: the vehicle "
                                    "has no such parameter")


def test_mission_rejected_by_the_vehicle(port, capsys):
    with FakeVehicle(port, sysid=5) as v:
        v.missions.validate = lambda t, items: (M.MAV_MISSION_UNSUPPORTED, "item 1: command 45080 not supported")
        rc, out, err = run(capsys, *conn(port), "mission", "upload", str(PAPER_PLAN))
        assert v.missions.items(0) == []
    assert rc == 1
    assert one_line(err) == "mission upload: rejected: MAV_MISSION_UNSUPPORTED (item 1: command 45080 not supported)"
