"""Benchmark: hostile frames into every port of a running stack, as PX4 would meet them.

    python bench/bench_fuzz.py [--frames N] [--instance I] [--seed S] [--hover-s S] [--only PORTS]

Four targets, each getting N frames (default 100 000): a quarter random bytes, a quarter damaged
frames, half valid MAVLink 2 frames of the messages that port handles (and of any dialect message)
with random field values (NaN, +-Inf, +-3e38, type extremes, random):

- `plant`:   the plant's TCP 4560+I+1, the fuzzer playing PX4 (random HIL_ACTUATOR_CONTROLS and
             friends as the answers to its HIL_SENSOR);
- `simlink`: the autopilot's simulator link, the fuzzer playing the simulator (TCP server on
             4560+I+2) with a plausible sensor stream and hostile frames mixed in;
- `api`, `gcs`: both ground UDP ports (14580+I, 18570+I) of a vehicle hovering at 2 m in lockstep.

Ground frames that may legitimately change the vehicle (PARAM_SET, MISSION_CLEAR_ALL, SET_MODE,
actions, signing, file writes, ...) are addressed to another system (77), so the vehicle must
ignore them; every other message, and the read-only commands, are addressed to the vehicle.
Printed per target: frames sent, process exits, tracebacks (unhandled exceptions) in the
process output, handler exceptions the autopilot contained and reported ("Internal error in ..."
STATUSTEXTs, autopilot.incidents), and for the hover: parameters and mission items changed, hover drift fuzzed vs
unfuzzed (the same window length, flown just before).
"""

from __future__ import annotations

import argparse
import math
import random
import re
import socket
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _fuzz import FrameFuzzer  # noqa: E402
from _stack import Stack, hover_error_m  # noqa: E402

from mavlink_dialect import Codec, mavlink as M  # noqa: E402

OTHER_SYSTEM = 77
def _ids(*names: str) -> set[int]:
    return {getattr(M, f"MAVLINK_MSG_ID_{n}") for n in names if hasattr(M, f"MAVLINK_MSG_ID_{n}")}


# Messages with a legitimate effect when addressed to the vehicle: sent to OTHER_SYSTEM only.
EFFECTFUL = _ids(
    "PARAM_SET", "PARAM_EXT_SET", "MISSION_CLEAR_ALL", "MISSION_COUNT", "MISSION_SET_CURRENT", "MISSION_ITEM",
    "MISSION_ITEM_INT", "MISSION_WRITE_PARTIAL_LIST", "SET_MODE", "COMMAND_LONG", "COMMAND_INT", "SETUP_SIGNING",
    "FILE_TRANSFER_PROTOCOL", "LOG_ERASE", "RC_CHANNELS_OVERRIDE", "MANUAL_CONTROL", "SET_HOME_POSITION",
    "SET_GPS_GLOBAL_ORIGIN", "SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT", "SET_ATTITUDE_TARGET",
    "SET_END_EFFECTOR_POSITION_TARGET", "FOLLOW_TARGET", "SET_ACTUATOR_CONTROL_TARGET", "PARAM_MAP_RC",
    "REQUEST_DATA_STREAM", "MANUAL_SETPOINT", "SAFETY_SET_ALLOWED_AREA", "CHANGE_OPERATOR_CONTROL",
    "SERIAL_CONTROL", "GIMBAL_MANAGER_SET_ATTITUDE", "GIMBAL_MANAGER_SET_PITCHYAW", "LOG_REQUEST_DATA",
)
# Messages without a target field that a PX4 ground link takes as vehicle input: not sent at all.
UNADDRESSABLE_INPUTS = _ids(
    "ODOMETRY", "VISION_POSITION_ESTIMATE", "VISION_SPEED_ESTIMATE", "GPS_INPUT", "GPS_RTCM_DATA", "HIL_GPS",
    "HIL_SENSOR", "HIL_STATE_QUATERNION", "HIL_STATE", "HIL_OPTICAL_FLOW", "HIL_RC_INPUTS_RAW", "HIL_CONTROLS",
    "HIL_ACTUATOR_CONTROLS", "LANDING_TARGET", "ATT_POS_MOCAP", "DISTANCE_SENSOR", "OBSTACLE_DISTANCE",
    "ADSB_VEHICLE", "OPTICAL_FLOW", "OPTICAL_FLOW_RAD", "TRAJECTORY_REPRESENTATION_WAYPOINTS",
    "TRAJECTORY_REPRESENTATION_BEZIER", "ONBOARD_COMPUTER_STATUS", "CELLULAR_STATUS", "UTM_GLOBAL_POSITION",
    "GENERATOR_STATUS", "BATTERY_STATUS", "ESC_STATUS", "IRLOCK_REPORT", "SIM_GROUND_TRUTH", "ARM_JOINT_STATE",
    "RADIO_STATUS", "LANDING_TARGET", "DEBUG_VECT", "NAMED_VALUE_FLOAT", "NAMED_VALUE_INT", "DEBUG",
)
# Commands that only read: the ones addressed to the vehicle (plus undefined numbers).
READ_ONLY_COMMANDS = (M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                      M.MAV_CMD_REQUEST_PROTOCOL_VERSION, M.MAV_CMD_GET_HOME_POSITION)
SIM_LINK_IDS = tuple(_ids("HIL_SENSOR", "HIL_GPS", "ODOMETRY", "HIL_STATE_QUATERNION", "ARM_JOINT_STATE",
                          "SIM_GROUND_TRUTH", "HEARTBEAT", "COMMAND_ACK", "COMMAND_LONG"))
PLANT_IDS = tuple(_ids("HIL_ACTUATOR_CONTROLS", "HEARTBEAT", "COMMAND_LONG", "COMMAND_INT", "HIL_SENSOR",
                       "SET_ACTUATOR_CONTROL_TARGET"))


# -- ground ports ----------------------------------------------------------------------------------

class GroundFuzzer:
    def __init__(self, seed: int, sysid: int):
        self.gen = FrameFuzzer(seed)
        self.rng = self.gen.rng
        self.sysid = sysid
        self.targeted = [i for i in M.mavlink_map if i not in EFFECTFUL | UNADDRESSABLE_INPUTS]
        self.handled_targeted = [i for i in (
            M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_PING, M.MAVLINK_MSG_ID_TIMESYNC,
            M.MAVLINK_MSG_ID_PARAM_REQUEST_READ, M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST,
            M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST, M.MAVLINK_MSG_ID_MISSION_REQUEST_INT,
            M.MAVLINK_MSG_ID_MISSION_REQUEST, M.MAVLINK_MSG_ID_MISSION_ACK, M.MAVLINK_MSG_ID_LOG_REQUEST_LIST,
            M.MAVLINK_MSG_ID_LOG_REQUEST_DATA, M.MAVLINK_MSG_ID_LOG_REQUEST_END, M.MAVLINK_MSG_ID_REQUEST_DATA_STREAM,
        )]

    def frame(self) -> bytes:
        rng = self.rng
        r = rng.random()
        if r < 0.15:  # a read-only command to the vehicle (or an undefined number)
            cmd = rng.choice(READ_ONLY_COMMANDS) if rng.random() < 0.7 else rng.randint(32000, 44999)
            mid = rng.choice((M.MAVLINK_MSG_ID_COMMAND_LONG, M.MAVLINK_MSG_ID_COMMAND_INT))
            msg = self.gen.message(mid, self.sysid, rng.choice((0, 1)))
            msg.command = cmd
            return self.gen.codec.pack(msg)
        if r < 0.35:  # something that would act, addressed to someone else
            mid = rng.choice(sorted(EFFECTFUL))
            return self.gen.codec.pack(self.gen.message(mid, OTHER_SYSTEM, rng.choice((0, 1))))
        ids = self.handled_targeted if r < 0.6 else self.targeted
        return self.gen.frame(ids, self.sysid, rng.choice((0, 1)))


def fuzz_udp(port: int, n: int, seed: int, sysid: int, rate_hz: float, stats: dict) -> None:
    fz = GroundFuzzer(seed, sysid)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    t0 = time.perf_counter()
    sent = 0
    for k in range(n):
        data = fz.frame()
        if k % 10 == 0 and fz.rng.random() < 0.3:  # several frames in one datagram, as a router does
            data += fz.frame() + fz.frame()
        try:
            s.sendto(data, ("127.0.0.1", port))
            sent += 1
        except OSError:
            pass
        due = t0 + (k + 1) / rate_hz
        while time.perf_counter() < due:
            time.sleep(max(0.0, min(0.002, due - time.perf_counter())))
    s.close()
    stats.update(sent=sent, wall_s=time.perf_counter() - t0, kinds=dict(fz.gen.kinds))


def snapshot_params(gs) -> dict[str, float]:
    gs.conn.mav.param_request_list_send(gs.sysid, 1)
    values: dict[str, float] = {}
    total = None
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (total is None or len(values) < total):
        m = gs.recv(1.0)
        if m is not None and m.get_type() == "PARAM_VALUE":
            total = m.param_count
            values[m.param_id] = m.param_value
    return values


def snapshot_mission(gs) -> list[tuple]:
    for _ in range(5):
        gs.conn.mav.mission_request_list_send(gs.sysid, 1, 0)
        c = gs.wait("MISSION_COUNT", 3.0)
        if c is not None:
            break
    else:
        return [("no MISSION_COUNT",)]
    items = []
    for seq in range(c.count):
        for _ in range(5):
            gs.conn.mav.mission_request_int_send(gs.sysid, 1, seq, 0)
            it = gs.wait("MISSION_ITEM_INT", 3.0, lambda m, s=seq: m.seq == s)
            if it is not None:
                items.append((it.seq, it.command, it.frame, it.x, it.y, it.z, it.param1, it.param2))
                break
    gs.conn.mav.mission_ack_send(gs.sysid, 1, 0, 0)
    return items


def upload_mission(gs) -> None:
    """Two local-frame waypoints, so that there is something a stray MISSION_CLEAR_ALL could lose."""
    wp = (0.0, 0.2, 0.0, math.nan)
    gs.upload_mission([(M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_LOCAL_NED, wp, 0, 0, -2.0),
                       (M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_LOCAL_NED, wp, 5000, 0, -2.0)])


def run_ground(a) -> dict:
    out: dict = {}
    # A fuzzed MANUAL_CONTROL is pilot input to the vehicle as much as a real one, and its loss then
    # returns the vehicle (NAV_RCL_ACT, as PX4): right, but the hover-drift comparison could not tell
    # that flight from damage, so the RC-loss action is off here (the failsafe has its own tests).
    # The fuzz must reach the handlers, not the kernel's drops: a receive budget (autopilot/main.py
    # RxBudget) of half a core per link, so every frame sent is read.
    with Stack(a.instance, lockstep_max=True,
               autopilot_args=["--speed-factor", "30", "--set", "NAV_RCL_ACT=0", "--ground-rx-share", "0.5"]) as st:
        gs = st.ground()
        gs.take_off(2.0)
        upload_mission(gs)
        params0, mission0 = snapshot_params(gs), snapshot_mission(gs)
        gs.positions(5.0)  # settle after the climb
        base = [hover_error_m(gs.positions(a.hover_s)) for _ in range(2)]
        stats = {"api": {}, "gcs": {}}
        threads = [threading.Thread(target=fuzz_udp, args=(port, a.frames, a.seed + k, gs.sysid, a.rate, stats[name]))
                   for k, (name, port) in enumerate((("api", 14580 + a.instance), ("gcs", 18570 + a.instance)))
                   if name in a.only]
        texts_before = len(gs.texts)
        for t in threads:
            t.start()
        fuzzed = []
        while any(t.is_alive() for t in threads):
            s = gs.positions(a.hover_s, timeout_s=60)
            if s:
                fuzzed.append(hover_error_m(s))
        for t in threads:
            t.join()
        after = [hover_error_m(gs.positions(a.hover_s))]
        params1, mission1 = snapshot_params(gs), snapshot_mission(gs)
        rejected = [t for t in gs.texts[texts_before:] if t.startswith("Internal error in")]
        changed = sorted(k for k in set(params0) | set(params1)
                         if not (params0.get(k) == params1.get(k) or (params0.get(k) != params0.get(k)
                                                                       and params1.get(k) != params1.get(k))))
        alive, tracebacks = st.alive(), st.tracebacks()
        st.stop()
        received = dict(re.findall(r"ground link (\w+): (\d+) messages", st.logs()["autopilot"]))
        out.update(stats=stats, alive=alive, tracebacks=tracebacks, rejected=len(rejected), received=received,
                   rejected_examples=sorted(set(rejected))[:5], params=len(params0), params_changed=changed,
                   mission_items=len(mission0), mission_changed=mission0 != mission1,
                   hover_unfuzzed_m=base + after, hover_fuzzed_m=fuzzed, log_tail=st.logs(),
                   texts=gs.texts[texts_before:])
    return out


# -- the plant, fuzzed by a fake PX4 -----------------------------------------------------------------

def run_plant(a) -> dict:
    inst = a.instance + 1
    st = Stack(inst, lockstep_max=True, start_autopilot=False).start()
    gen = FrameFuzzer(a.seed + 10, system_id=1, component_id=1)
    codec = Codec(1, 1)
    sent = sensors = valid_replies = 0
    nonfinite = 0
    try:
        deadline = time.monotonic() + 60.0  # the plant may take a while to start on a loaded machine
        while True:
            try:
                s = socket.create_connection(("127.0.0.1", 4560 + inst), timeout=10)
                break
            except ConnectionRefusedError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        s.settimeout(1.0)
        s.sendall(codec.pack(M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 0, 3)))
        t0 = time.perf_counter()
        while sent < a.frames:
            try:
                data = s.recv(65536)
            except socket.timeout:
                data = b""
            for m in codec.parse(data):
                if m.get_msgId() != M.MAVLINK_MSG_ID_HIL_SENSOR:
                    continue
                sensors += 1
                if not all(math.isfinite(v) for v in (m.xacc, m.yacc, m.zacc, m.xgyro, m.abs_pressure)):
                    nonfinite += 1
                # The lockstep answer first (hostile values half the time: NaN, Inf, extremes), then
                # the junk: a stray magic byte at the end of a stream holds back what follows it.
                if gen.rng.random() < 0.5:
                    ctl = [gen.value("float", 0) for _ in range(16)]
                else:
                    ctl = [gen.rng.uniform(0.0, 0.6) for _ in range(4)] + [0.0] * 12
                    valid_replies += 1
                burst = codec.pack(M.MAVLink_hil_actuator_controls_message(m.time_usec, ctl, 128 | 1, 1))
                burst += b"".join(gen.frame(PLANT_IDS, 1, 1) for _ in range(4))
                sent += 4
                s.sendall(burst)
        wall = time.perf_counter() - t0
        # After the storm: does the plant still answer a well-behaved PX4?
        sensors_after = 0
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and sensors_after < 50:
            try:
                data = s.recv(65536)
            except socket.timeout:
                continue
            for m in codec.parse(data):
                if m.get_msgId() == M.MAVLINK_MSG_ID_HIL_SENSOR:
                    sensors_after += 1
                    s.sendall(codec.pack(M.MAVLink_hil_actuator_controls_message(m.time_usec, [0.0] * 16, 0, 0)))
        s.close()
    finally:
        time.sleep(0.5)
        alive, tracebacks = st.alive(), st.tracebacks()
        st.stop()
    return dict(sent=sent, wall_s=wall, hil_sensor=sensors, nonfinite_sensor=nonfinite, valid_replies=valid_replies,
                answers_after=sensors_after, alive=alive, tracebacks=tracebacks, kinds=dict(gen.kinds))


# -- the autopilot's simulator link, fuzzed by a fake simulator ----------------------------------------

def run_simlink(a) -> dict:
    inst = a.instance + 2
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(("127.0.0.1", 4560 + inst))
    srv.listen(1)
    st = Stack(inst, lockstep_max=True, start_autopilot=False)
    st._start("autopilot", [sys.executable, "-m", "autopilot.main", "--instance", str(inst),
                            "--params-file", str(st.dir / "params.txt")])
    srv.settimeout(30)
    conn, _ = srv.accept()
    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    conn.settimeout(0.2)
    gen = FrameFuzzer(a.seed + 20, system_id=1, component_id=200)
    codec = Codec(1, 200)
    rng = random.Random(a.seed)
    t_us = 1_000_000
    sent = replies = nonfinite_out = 0
    reconnects = 0
    t0 = time.perf_counter()
    try:
        while sent < a.frames:
            t_us += 2000
            k = t_us // 2000
            # A plausible vehicle at rest: accel, gyro, mag, baro; motion capture at 100 Hz; joints.
            burst = codec.pack(M.MAVLink_hil_sensor_message(t_us, 0.0, 0.0, -9.80665, 0.0, 0.0, 0.0, 0.2137,
                                                            0.0112, 0.4295, 955.0, 0.0, 488.0, 20.0, 0x1FFF, 0))
            if k % 5 == 0:
                burst += codec.pack(M.MAVLink_odometry_message(
                    t_us, M.MAV_FRAME_LOCAL_FRD, M.MAV_FRAME_BODY_FRD, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                    0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [math.nan] * 21, [math.nan] * 21, 0, M.MAV_ESTIMATOR_TYPE_MOCAP, 100))
                burst += codec.pack(M.MAVLink_arm_joint_state_message(t_us, 2, [0.0, 0.0, math.nan, math.nan], [0.0, 0.0, math.nan, math.nan],
                                                                  [math.nan] * 4))
            for _ in range(rng.randint(1, 3)):
                burst += gen.frame(SIM_LINK_IDS, 1, 1)
                sent += 1
            try:
                conn.sendall(burst)
            except OSError:
                reconnects += 1
                srv.settimeout(10)
                try:
                    conn, _ = srv.accept()  # a live autopilot reconnects after a broken link
                except OSError:
                    break
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                conn.settimeout(0.2)
                continue
            try:
                data = conn.recv(65536)
            except socket.timeout:
                data = b""
            except OSError:
                data = b""
            for m in codec.parse(data):
                if m.get_msgId() == M.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
                    replies += 1
                    if not all(math.isfinite(c) for c in m.controls):
                        nonfinite_out += 1
        wall = time.perf_counter() - t0
        time.sleep(0.5)
    finally:
        alive, tracebacks = st.alive(), st.tracebacks()
        conn.close()
        srv.close()
        st.stop()
    return dict(sent=sent, wall_s=wall, actuator_replies=replies, nonfinite_controls=nonfinite_out,
                reconnects=reconnects, alive=alive, tracebacks=tracebacks, kinds=dict(gen.kinds),
                log_tail=st.logs())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100_000, help="frames per port")
    ap.add_argument("--instance", type=int, default=2, help="hover stack instance (plant I+1, sim link I+2)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--hover-s", type=float, default=10.0, help="sensor seconds per hover-drift window")
    ap.add_argument("--rate", type=float, default=1500.0, help="ground frames per second per port (the autopilot runs with --ground-rx-share 0.5 here, so its receive budget takes them all)")
    ap.add_argument("--only", default="plant,simlink,api,gcs")
    a = ap.parse_args()
    a.only = set(a.only.split(","))
    failures = []
    if "plant" in a.only:
        r = run_plant(a)
        print(f"plant TCP (fake PX4): {r['sent']} frames in {r['wall_s']:.1f} s {r['kinds']}; "
              f"alive {r['alive']}; tracebacks {r['tracebacks']}; HIL_SENSOR {r['hil_sensor']} "
              f"(non-finite {r['nonfinite_sensor']}); well-behaved replies answered after: {r['answers_after']}")
        if not all(r["alive"].values()) or any(r["tracebacks"].values()) or r["nonfinite_sensor"] or r["answers_after"] < 50:
            failures.append("plant")
    if "simlink" in a.only:
        r = run_simlink(a)
        print(f"autopilot sim link (fake simulator): {r['sent']} frames in {r['wall_s']:.1f} s {r['kinds']}; "
              f"alive {r['alive']}; tracebacks {r['tracebacks']}; actuator replies {r['actuator_replies']} "
              f"(non-finite {r['nonfinite_controls']}); reconnects {r['reconnects']}")
        if not all(r["alive"].values()) or any(r["tracebacks"].values()) or r["nonfinite_controls"] or r["reconnects"]:
            failures.append("simlink")
            print(r["log_tail"]["autopilot"][-3000:])
    if a.only & {"api", "gcs"}:
        r = run_ground(a)
        for name, s in r["stats"].items():
            if s:
                print(f"ground {name}: {s['sent']} datagrams in {s['wall_s']:.1f} s {s['kinds']}")
        unf, fz = r["hover_unfuzzed_m"], r["hover_fuzzed_m"]
        print(f"autopilot ground links: messages decoded {r['received']}")
        print(f"hovering stack: alive {r['alive']}; tracebacks {r['tracebacks']}; contained handler exceptions "
              f"{r['rejected']} {r['rejected_examples']}; parameters changed {len(r['params_changed'])} of "
              f"{r['params']} {r['params_changed'][:10]}; mission changed {r['mission_changed']} "
              f"({r['mission_items']} items)")
        print(f"hover drift over {a.hover_s:g} s windows [m]: unfuzzed {', '.join(f'{x:.4f}' for x in unf)}; "
              f"fuzzed {', '.join(f'{x:.4f}' for x in fz)}")
        said = [t for t in r["texts"] if not t.startswith(("Rejected", "rejected"))]
        print(f"the vehicle said during and after the fuzz ({len(r['texts'])} STATUSTEXTs), the last 12: {said[-12:]}")
        ok_drift = max(fz, default=math.inf) <= 1.2 * max(unf) + 0.002
        print(f"fuzzed drift within the unfuzzed range (max fuzzed <= 1.2 x max unfuzzed + 2 mm): {ok_drift}")
        if (not all(r["alive"].values()) or any(r["tracebacks"].values()) or r["rejected"] or r["params_changed"]
                or r["mission_changed"] or not ok_drift):
            failures.append("ground")
            print(r["log_tail"]["autopilot"][-3000:])
    print("RESULT:", "PASS" if not failures else f"FAIL ({', '.join(failures)})")


if __name__ == "__main__":
    main()
