"""QGroundControl's initial connect against the real stack, in pymavlink on the GCS link: `amv-sitl
--lockstep-max` in the background, a ground station listening on UDP 14550 as QGC does (sysid 255,
compid 190), then QGC's InitialConnectStateMachine steps in order:

1. a HEARTBEAT from the vehicle's autopilot component (sysid I + 1, compid 1, MAV_AUTOPILOT_PX4);
2. REQUEST_MESSAGE(AUTOPILOT_VERSION) -> AUTOPILOT_VERSION with MISSION_INT, FENCE and RALLY (QGC
   downloads fence and rally only when those bits are set) and the COMMAND_ACK;
3. the full parameter download: PARAM_REQUEST_LIST, every index 0..param_count-1 collected, missing
   ones re-requested by index (PARAM_REQUEST_READ, param_index >= 0) as QGC's ParameterManager does;
   the first pass drops some indices on purpose to exercise that path;
4. mission, geofence and rally downloads (MISSION_REQUEST_LIST per mission_type -> MISSION_COUNT ->
   MISSION_REQUEST_INT per item -> MISSION_ITEM_INT -> MISSION_ACK).

A second test uploads a plan of all three types (QGC's Plan view), downloads it back verbatim, and
clears it. The GCS port 14550 is shared by every vehicle instance, so only the vehicle's sysid is
listened to and replies go to its GCS-link address (127.0.0.1:18570 + I), not to whoever sent last.
"""

from __future__ import annotations

import math
import os
import shlex
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

os.environ["MAVLINK20"] = "1"
from mavlink_dialect import register_with_mavutil  # noqa: E402
from pymavlink import mavutil  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
GCS_PORT = 14550
QGC_SYSID, QGC_COMPID = 255, 190
MAV_AUTOPILOT_PX4 = 12
CONNECT_BUDGET_S = 60.0

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

register_with_mavutil()
M = mavutil.mavlink  # set by mavlink_connection(dialect=...) below; refreshed in the fixture


def _udp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("0.0.0.0", port))
            return True
        except OSError:
            return False


class Gcs:
    """A QGC-like ground station on the shared GCS port, talking to one vehicle."""

    def __init__(self, sysid: int, vehicle_addr: tuple[str, int]):
        global M
        self.conn = mavutil.mavlink_connection(f"udpin:0.0.0.0:{GCS_PORT}", source_system=QGC_SYSID,
                                               source_component=QGC_COMPID, dialect="aerial_manipulation")
        M = mavutil.mavlink
        self.sysid = sysid
        self.addr = vehicle_addr
        # mavudp in udpin mode replies to the last sender; other instances share 14550.
        self.conn.write = lambda buf: self.conn.port.sendto(buf, self.addr)
        self.mav = self.conn.mav
        self._next_hb = 0.0
        self.statustexts: list[str] = []
        self.others: set[int] = set()  # other sysids heard on the port

    def close(self) -> None:
        self.conn.close()

    def heartbeat(self) -> None:
        now = time.monotonic()
        if now >= self._next_hb:
            self._next_hb = now + 1.0
            self.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)

    def recv(self, types, timeout_s: float, cond=lambda m: True):
        """The next message of `types` from the vehicle's autopilot that satisfies cond, or None."""
        types = [types] if isinstance(types, str) else list(types)
        deadline = time.monotonic() + timeout_s
        while True:
            self.heartbeat()
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            m = self.conn.recv_match(blocking=True, timeout=min(0.1, left))
            if m is None:
                continue
            if m.get_srcSystem() != self.sysid:
                if m.get_type() == "HEARTBEAT":
                    self.others.add(m.get_srcSystem())
                continue
            if m.get_srcComponent() != 1:
                continue
            if m.get_type() == "STATUSTEXT":
                self.statustexts.append(m.text)
            if m.get_type() in types and cond(m):
                return m

    def command_long(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(self.sysid, 1, command, 0, *p)


@pytest.fixture(scope="module")
def vehicle(instance_picker, tmp_path_factory):
    deadline = time.monotonic() + 60
    while not _udp_free(GCS_PORT):  # another ground station (a test elsewhere) holds it
        if time.monotonic() > deadline:
            pytest.skip(f"UDP {GCS_PORT} stays busy (another ground station is running)")
        time.sleep(1.0)
    instance = instance_picker()
    sysid = instance + 1
    out = tmp_path_factory.mktemp("qgc")
    gcs = Gcs(sysid, ("127.0.0.1", 18570 + instance))
    env = dict(os.environ, XDG_STATE_HOME=str(out / "state"))
    hold = f"{shlex.quote(sys.executable)} -c 'import time; time.sleep(170)'"
    log = open(out / "sitl.log", "w")
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "sim.launcher", "--instance", str(instance), "--lockstep-max",
                             "--run", hold], cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        yield {"gcs": gcs, "sysid": sysid, "instance": instance, "t0": t0, "log": out / "sitl.log", "proc": proc}
    finally:
        proc.terminate()  # the launcher stops the plant and the autopilot
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()
        gcs.close()


def _log_tail(v) -> str:
    try:
        return Path(v["log"]).read_text()[-3000:]
    except OSError:
        return ""


def download(gcs: Gcs, mission_type: int, timeout_s: float = 10.0) -> list:
    """QGC's PlanManager read: REQUEST_LIST -> COUNT -> REQUEST_INT each (retried) -> ITEM_INT -> ACK."""
    count = None
    for _ in range(5):
        gcs.mav.mission_request_list_send(gcs.sysid, 1, mission_type)
        m = gcs.recv("MISSION_COUNT", 1.0, lambda m: m.mission_type == mission_type)
        if m is not None:
            count = m.count
            break
    assert count is not None, f"no MISSION_COUNT for mission_type {mission_type}"
    items = []
    for seq in range(count):
        item = None
        for _ in range(5):
            gcs.mav.mission_request_int_send(gcs.sysid, 1, seq, mission_type)
            item = gcs.recv("MISSION_ITEM_INT", 1.0, lambda m: m.seq == seq and m.mission_type == mission_type)
            if item is not None:
                break
        assert item is not None, f"no MISSION_ITEM_INT {seq} of mission_type {mission_type}"
        items.append(item)
    gcs.mav.mission_ack_send(gcs.sysid, 1, M.MAV_MISSION_ACCEPTED, mission_type)
    return items


def upload(gcs: Gcs, mission_type: int, items: list[dict]) -> int:
    """QGC's PlanManager write: COUNT -> answer each MISSION_REQUEST_INT -> the final MISSION_ACK type."""
    gcs.mav.mission_count_send(gcs.sysid, 1, len(items), mission_type)
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline:
        m = gcs.recv(("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"), 2.0,
                     lambda m: m.mission_type == mission_type)
        if m is None:
            gcs.mav.mission_count_send(gcs.sysid, 1, len(items), mission_type)  # QGC retries the count
            continue
        if m.get_type() == "MISSION_ACK":
            return m.type
        assert m.get_type() == "MISSION_REQUEST_INT", "the vehicle asked for a float MISSION_ITEM"
        it = items[m.seq]
        gcs.mav.mission_item_int_send(gcs.sysid, 1, m.seq, it["frame"], it["command"], 0, 1,
                                      *it["params"], it["x"], it["y"], it["z"], mission_type)
    pytest.fail(f"upload of mission_type {mission_type} did not finish")


def test_qgc_initial_connect_sequence(vehicle, record_flight_time):
    gcs, sysid = vehicle["gcs"], vehicle["sysid"]
    t_start = time.monotonic()
    steps: dict[str, float] = {}

    # 1. the vehicle's heartbeat (QGC creates a vehicle only for compid 1, non-GCS type)
    hb = gcs.recv("HEARTBEAT", 30.0, lambda m: m.type not in (M.MAV_TYPE_GCS, M.MAV_TYPE_GENERIC))
    assert hb is not None, f"no HEARTBEAT from sysid {sysid} compid 1 on UDP {GCS_PORT}\n{_log_tail(vehicle)}"
    assert hb.autopilot == MAV_AUTOPILOT_PX4, hb
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, hb
    assert hb.get_srcSystem() == sysid and hb.get_srcComponent() == 1
    steps["heartbeat"] = time.monotonic() - t_start

    # 2. AUTOPILOT_VERSION via REQUEST_MESSAGE (QGC retries; PX4 sends the message before the ACK)
    av = ack = None
    for _ in range(4):
        gcs.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        deadline = time.monotonic() + 1.5
        while (av is None or ack is None) and time.monotonic() < deadline:
            m = gcs.recv(("AUTOPILOT_VERSION", "COMMAND_ACK"), deadline - time.monotonic(),
                         lambda m: m.get_type() == "AUTOPILOT_VERSION" or m.command == M.MAV_CMD_REQUEST_MESSAGE)
            if m is None:
                break
            if m.get_type() == "AUTOPILOT_VERSION":
                av = m
            else:
                ack = m
        if av is not None and ack is not None:
            break
    assert av is not None, "no AUTOPILOT_VERSION"
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
    assert ack.target_system == QGC_SYSID and ack.target_component == QGC_COMPID, ack
    caps = av.capabilities
    for bit in ("MISSION_INT", "MISSION_FENCE", "MISSION_RALLY", "MAVLINK2", "COMMAND_INT", "PARAM_FLOAT"):
        assert caps & getattr(M, f"MAV_PROTOCOL_CAPABILITY_{bit}"), f"capability {bit} missing: {caps:#x}"
    major, minor = av.flight_sw_version >> 24, (av.flight_sw_version >> 16) & 0xFF
    assert (major, minor) >= (1, 13), f"flight_sw_version {av.flight_sw_version:#x} is not a PX4 QGC knows"
    steps["autopilot_version"] = time.monotonic() - t_start

    # 3. the parameter download, with QGC's re-request of missing indices
    def dropped_first_pass(i: int) -> bool:
        return i % 7 == 3  # a lossy first pass: these must come back by index

    params: dict[int, tuple[str, float, int]] = {}
    count = None
    gcs.mav.param_request_list_send(sysid, 1)
    rerequested: set[int] = set()
    first_pass = True
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        m = gcs.recv("PARAM_VALUE", 1.0)
        if m is not None:
            if m.param_index >= 65535 or m.param_index < 0:  # _HASH_CHECK or a by-name echo
                continue
            if count is None:
                count = m.param_count
            assert m.param_count == count, f"param_count changed: {count} -> {m.param_count}"
            if first_pass and dropped_first_pass(m.param_index) and m.param_index not in rerequested:
                continue
            params[m.param_index] = (m.param_id, m.param_value, m.param_type)
            if count is not None and len(params) == count:
                break
            continue
        # quiet for a second: the list stream is over; ask for the missing indices (QGC: by index)
        assert count is not None, "no PARAM_VALUE after PARAM_REQUEST_LIST"
        first_pass = False
        missing = [i for i in range(count) if i not in params]
        for i in missing:
            rerequested.add(i)
            gcs.mav.param_request_read_send(sysid, 1, b"", i)
    assert count is not None and len(params) == count, (
        f"{len(params)} of {count} parameters; missing {sorted(set(range(count or 0)) - set(params))[:20]}")
    assert rerequested and rerequested >= {i for i in range(count) if dropped_first_pass(i)}
    names = [params[i][0] for i in range(count)]
    assert len(set(names)) == count, "parameter names are not unique"
    by_name = {n: (v, t) for n, v, t in params.values()}
    for name in ("MIS_TAKEOFF_ALT", "RTL_RETURN_ALT", "COM_OF_LOSS_T", "SYS_AUTOSTART", "MAV_SYS_ID"):
        assert name in by_name, f"{name} missing from the parameter list"
    assert all(t in (M.MAV_PARAM_TYPE_REAL32, M.MAV_PARAM_TYPE_INT32) for _, t in by_name.values())
    assert by_name["MIS_TAKEOFF_ALT"][1] == M.MAV_PARAM_TYPE_REAL32
    assert math.isclose(by_name["MIS_TAKEOFF_ALT"][0], 2.0, rel_tol=1e-6)
    autostart, t = by_name["SYS_AUTOSTART"]
    assert t == M.MAV_PARAM_TYPE_INT32
    # PX4 encodes INT32 bytewise: the integer's 4 bytes in the float field (QGC decodes it that way)
    assert struct.unpack("<i", struct.pack("<f", autostart))[0] == 4001
    steps["parameters"] = time.monotonic() - t_start

    # 4. mission, geofence, rally (FENCE and RALLY capability bits are set, so QGC reads all three)
    for mission_type in (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY):
        items = download(gcs, mission_type)
        assert [it.seq for it in items] == list(range(len(items)))
    steps["missions"] = time.monotonic() - t_start

    total = time.monotonic() - t_start
    record_flight_time("qgc connect sequence", total, vehicle["instance"])
    print(f"QGC connect steps (s since start): {steps}; {count} parameters, re-requested {len(rerequested)}")
    mav_sys_id = struct.unpack("<i", struct.pack("<f", by_name["MAV_SYS_ID"][0]))[0]
    if mav_sys_id != sysid:
        print(f"note: parameter MAV_SYS_ID = {mav_sys_id}, but the vehicle's system id is {sysid}")
    assert total < CONNECT_BUDGET_S, steps
    assert not [s for s in gcs.statustexts if "timeout" in s.lower() or "ignored" in s.lower()], gcs.statustexts


def test_qgc_plan_upload_download_and_clear(vehicle):
    gcs, sysid = vehicle["gcs"], vehicle["sysid"]
    assert gcs.recv("HEARTBEAT", 30.0) is not None, _log_tail(vehicle)
    pos = gcs.recv("GLOBAL_POSITION_INT", 30.0, lambda m: m.lat != 0 or m.lon != 0)
    assert pos is not None, "no GLOBAL_POSITION_INT with a position on the GCS link"
    lat, lon = pos.lat, pos.lon
    nan = math.nan
    half = 4500  # degE7: a fence square of about 100 m around the vehicle
    plan = {
        M.MAV_MISSION_TYPE_MISSION: [
            dict(frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command=M.MAV_CMD_NAV_TAKEOFF,
                 params=(nan, nan, nan, nan), x=0, y=0, z=2.0),
            dict(frame=M.MAV_FRAME_LOCAL_NED, command=M.MAV_CMD_NAV_END_EFFECTOR_WAYPOINT,
                 params=(3.0, 0.005, 0.0, 0.0), x=round(0.6 * 1e4), y=round(-0.2 * 1e4), z=-1.5),
            dict(frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command=M.MAV_CMD_NAV_LAND,
                 params=(nan, nan, nan, nan), x=0, y=0, z=0.0),
        ],
        M.MAV_MISSION_TYPE_FENCE: [
            dict(frame=M.MAV_FRAME_GLOBAL_INT, command=M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                 params=(4.0, 0.0, 0.0, 0.0), x=lat + dx * half, y=lon + dy * half, z=0.0)
            for dx, dy in ((-1, -1), (1, -1), (1, 1), (-1, 1))
        ],
        M.MAV_MISSION_TYPE_RALLY: [
            dict(frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command=M.MAV_CMD_NAV_RALLY_POINT,
                 params=(0.0, 0.0, 0.0, 0.0), x=lat + 500, y=lon - 500, z=10.0),
        ],
    }
    for mission_type, items in plan.items():
        result = upload(gcs, mission_type, items)
        assert result == M.MAV_MISSION_ACCEPTED, (mission_type, result, gcs.statustexts[-5:])
    for mission_type, items in plan.items():
        got = download(gcs, mission_type)
        assert len(got) == len(items), mission_type
        for sent, back in zip(items, got):
            assert (back.frame, back.command, back.x, back.y) == (sent["frame"], sent["command"], sent["x"],
                                                                  sent["y"]), back
            assert math.isclose(back.z, sent["z"], abs_tol=1e-6), back
            for a, b in zip((back.param1, back.param2, back.param3, back.param4), sent["params"]):
                assert (math.isnan(a) and math.isnan(b)) or math.isclose(a, b, rel_tol=1e-6), back
        if mission_type == M.MAV_MISSION_TYPE_MISSION:
            assert [it.current for it in got] == [1, 0, 0], "current item is not the first one"
    # QGC's "clear vehicle" for all three types
    gcs.mav.mission_clear_all_send(sysid, 1, M.MAV_MISSION_TYPE_ALL)
    ack = gcs.recv("MISSION_ACK", 5.0, lambda m: m.mission_type == M.MAV_MISSION_TYPE_ALL)
    assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED, ack
    for mission_type in plan:
        assert download(gcs, mission_type) == [], mission_type
