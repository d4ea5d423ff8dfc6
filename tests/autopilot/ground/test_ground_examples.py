"""The upstream MAVSDK-Python flight examples (examples/*.py of mavlink/MAVSDK-Python, and the mavsdk
4.x asyncio examples), each flown again here as the example drives the vehicle: the same messages
MAVSDK sends for its calls, the same timing, on the in-process vehicle with a real plant and fake
time. The examples themselves cannot be fetched in CI, so these are this project's own re-tellings.

Each flight is judged as its ULog would be: the largest tilt of the real vehicle stays within
MPC_TILTMAX_AIR, no rotor is saturated for more than 0.5 s in a row, the failure detector never
fires, and the vehicle does what the example intends (checked from the state, not from replies).
"""

from __future__ import annotations

import math
import random

import pytest

from mavlink_dialect import mavlink as M

NAN = math.nan
ARM = M.MAV_CMD_COMPONENT_ARM_DISARM
OK = M.MAV_RESULT_ACCEPTED
LOCAL_NED, BODY_NED = M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED
REL_ALT_INT = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
# MAVSDK's offboard type masks (offboard_impl.cpp)
POSITION_NED = 2552  # x, y, z, yaw
POSITION_VELOCITY_NED = 2496  # x, y, z, vx, vy, vz, yaw
VELOCITY_NED = 2503  # vx, vy, vz, yaw
VELOCITY_BODY = 1479  # vx, vy, vz, yaw rate
ATTITUDE = 7  # attitude + thrust, body rates ignored
MAVSDK_OFFBOARD_HZ = 20.0
# Where the examples fly (PX4 SITL's default home is the vehicle's too)
ZURICH_WP = [(47.398039859999997, 8.5455725400000002), (47.398036222362471, 8.5450146439425509),
             (47.397825620791885, 8.5450092830163271)]


# -- what MAVSDK sends ------------------------------------------------------------------------------

def pos_sp(x, y, z, yaw_deg=0.0, mask=POSITION_NED, vx=0.0, vy=0.0, vz=0.0, frame=LOCAL_NED, yaw_rate_deg=0.0):
    return M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, frame, mask, x, y, z, vx, vy, vz, 0.0, 0.0, 0.0, math.radians(yaw_deg), math.radians(yaw_rate_deg))


def vel_ned(vn, ve, vd, yaw_deg):
    return pos_sp(0.0, 0.0, 0.0, yaw_deg, VELOCITY_NED, vn, ve, vd)


def vel_body(fwd, right, down, yaw_rate_deg):
    return pos_sp(0.0, 0.0, 0.0, 0.0, VELOCITY_BODY, fwd, right, down, BODY_NED, yaw_rate_deg)


def attitude(roll_deg, pitch_deg, yaw_deg, thrust):
    r, p, y = (math.radians(a) / 2 for a in (roll_deg, pitch_deg, yaw_deg))
    q = [math.cos(r) * math.cos(p) * math.cos(y) + math.sin(r) * math.sin(p) * math.sin(y),
         math.sin(r) * math.cos(p) * math.cos(y) - math.cos(r) * math.sin(p) * math.sin(y),
         math.cos(r) * math.sin(p) * math.cos(y) + math.sin(r) * math.cos(p) * math.sin(y),
         math.cos(r) * math.cos(p) * math.sin(y) - math.sin(r) * math.sin(p) * math.cos(y)]
    return M.MAVLink_set_attitude_target_message(0, 1, 1, ATTITUDE, q, 0.0, 0.0, 0.0, thrust)


class Offboard:
    """MAVSDK's Offboard plugin: the last setpoint is re-sent at 20 Hz while the script sleeps."""

    def __init__(self, sim):
        self.sim = sim
        self.msg = None

    def set(self, msg) -> None:
        self.msg = msg
        self.sim.send(msg)

    def sleep(self, seconds: float, hook=None) -> None:
        for _ in range(int(round(seconds * MAVSDK_OFFBOARD_HZ))):
            self.sim.send(self.msg)
            self.sim.fly(1.0 / MAVSDK_OFFBOARD_HZ, hook=hook)

    def start(self) -> None:
        assert self.sim.set_mode(6, 0).result == OK


def global_of(sim, n, e, d):
    lat, lon, alt = sim.commander.origin.to_global(n, e, d)
    return int(round(lat * 1e7)), int(round(lon * 1e7)), alt


def local_of(sim, lat, lon, alt_amsl=0.0):
    return sim.commander.origin.to_local(lat, lon, alt_amsl)


def home_amsl(sim) -> float:
    return sim.commander.origin.alt_m - sim.home[2]


def arm(sim) -> None:
    assert sim.command(ARM, 1).result == OK


def takeoff(sim) -> None:
    assert sim.command(M.MAV_CMD_NAV_TAKEOFF).result == OK


def land_and_wait(sim, timeout_s=60.0) -> None:
    assert sim.command(M.MAV_CMD_NAV_LAND).result == OK
    assert sim.fly(timeout_s, until=lambda: not sim.armed)


def horizontal(a, b) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def flew_clean(sim) -> None:
    """The three properties every example is judged by, from every physics step of the flight."""
    assert sim.watch.max_tilt_deg <= sim.params["MPC_TILTMAX_AIR"], sim.watch.max_tilt_deg
    assert sim.watch.longest_saturation_s <= 0.5, sim.watch.longest_saturation_s
    texts = sim.texts(link="api")
    assert not any("failure detected" in t for t in texts), texts


def mission_item(sim, seq, frame, command, p1=NAN, p2=NAN, p3=NAN, p4=NAN, x=0, y=0, z=0.0, current=0, mtype=0):
    return sim.item(seq, frame, command, p1, p2, p3, p4, x, y, z, current, mtype)


@pytest.fixture
def ready(ground_sim):
    """On the ground, home and global position valid: where every example starts."""
    return ground_sim


# -- action: takeoff_and_land, telemetry_takeoff_and_land, goto ------------------------------------

def test_takeoff_and_land_example(ready):
    # Given the example: arm, takeoff, sleep 10 s, land (the classic and the mavsdk 4.x one alike)
    sim = ready
    arm(sim)
    takeoff(sim)
    heights = []
    sim.fly(10.0, hook=lambda s: heights.append(s.height()))
    land_and_wait(sim)
    # Then it climbed to MIS_TAKEOFF_ALT, held there, and came down and disarmed where it took off
    assert max(heights) == pytest.approx(sim.params["MIS_TAKEOFF_ALT"], abs=0.15)
    assert heights[-1] == pytest.approx(sim.params["MIS_TAKEOFF_ALT"], abs=0.05)
    assert horizontal(sim.truth_pos, sim.home) < 0.1 and abs(sim.height()) < 0.05
    flew_clean(sim)


def test_telemetry_takeoff_and_land_example(ready):
    # Given the example: set_takeoff_altitude(10) (PARAM_SET MIS_TAKEOFF_ALT), arm, takeoff, 10 s, land,
    # watching landed_state
    sim = ready
    sim.param_set("MIS_TAKEOFF_ALT", 10.0)
    arm(sim)
    takeoff(sim)
    states = []

    def record(s):
        ls = s.commander.landed_state
        if not states or states[-1] != ls:
            states.append(ls)
    sim.fly(10.0, hook=record)
    top = sim.height()
    assert sim.command(M.MAV_CMD_NAV_LAND).result == OK
    assert sim.fly(60.0, until=lambda: not sim.armed, hook=record)
    # Then it reached 10 m within the 10 s, and landed_state went TAKEOFF -> IN_AIR -> LANDING -> ON_GROUND
    assert top == pytest.approx(10.0, abs=0.3)
    assert states == [M.MAV_LANDED_STATE_TAKEOFF, M.MAV_LANDED_STATE_IN_AIR, M.MAV_LANDED_STATE_LANDING,
                      M.MAV_LANDED_STATE_ON_GROUND]
    flew_clean(sim)


def test_goto_example(ready):
    # Given the example: arm, takeoff, 1 s later goto_location(47.397606, 8.543060, home + 20 m, yaw 0)
    # (DO_REPOSITION, COMMAND_INT, param4 = yaw in radians), 191 m west of home, still climbing
    sim = ready
    arm(sim)
    takeoff(sim)
    sim.fly(1.0)
    lat, lon = 47.397606, 8.543060
    alt = home_amsl(sim) + 20.0
    mark = sim.mark()
    ack = sim.command_int(M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_INT, -1, 1, NAN, 0.0,
                          int(lat * 1e7), int(lon * 1e7), alt)
    target = local_of(sim, lat, lon, alt)
    speeds = []
    arrived = sim.fly(90.0, until=lambda: math.dist(sim.pos, target) < 0.2,
                      hook=lambda s: speeds.append(math.hypot(*s.state.vel_ned_m_s[:2])))
    sim.fly(3.0)
    # Then it is ACCEPTED, the mode goes HOLD, the climb is reported done, and the vehicle flies there
    # at MPC_XY_CRUISE and holds at the point with the heading asked for
    assert ack.result == OK and sim.nav == "LOITER"
    assert arrived and math.dist(sim.truth_pos, target) < 0.15
    assert max(speeds) == pytest.approx(sim.params["MPC_XY_CRUISE"], abs=0.3)
    assert abs(sim.state.yaw_rad) < math.radians(3)
    assert sim.commander.landed_state == M.MAV_LANDED_STATE_IN_AIR
    assert "Takeoff denied" not in " ".join(sim.texts(mark))
    flew_clean(sim)


# -- missions: mission, mission_raw, mission_import, the 4.x mission --------------------------------

def mavsdk_mission(sim, points, rel_alt, speed, fly_through, rtl_after):
    """MAVSDK's Mission plugin items: NAV_WAYPOINT (relative altitude; hold 0 when flown through, else
    0.5 s; acceptance radius NaN -> the vehicle's), DO_CHANGE_SPEED after each with a speed, RTL last."""
    items, seq = [], 0
    for lat, lon in points:
        items.append(mission_item(sim, seq, REL_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, 0.0 if fly_through else 0.5, NAN,
                                  0.0, NAN, int(lat * 1e7), int(lon * 1e7), rel_alt, current=int(seq == 0)))
        seq += 1
        if speed:
            items.append(mission_item(sim, seq, M.MAV_FRAME_MISSION, M.MAV_CMD_DO_CHANGE_SPEED, 1, speed, -1, 0))
            seq += 1
    if rtl_after:
        items.append(mission_item(sim, seq, M.MAV_FRAME_MISSION, M.MAV_CMD_NAV_RETURN_TO_LAUNCH))
    return items


def test_mission_example(ready):
    # Given the example: three waypoints 25 m up at 10 m/s, flown through, return to launch after the
    # mission, uploaded on the ground, then arm and start_mission (no takeoff item)
    sim = ready
    items = mavsdk_mission(sim, ZURICH_WP, 25.0, 10.0, True, True)
    assert sim.upload(items).type == M.MAV_MISSION_ACCEPTED
    arm(sim)
    assert sim.set_mode(4, 4).result == OK
    wps = [local_of(sim, lat, lon) for lat, lon in ZURICH_WP]
    closest = [math.inf] * 3
    heights = []

    def track(s):
        for i, w in enumerate(wps):
            closest[i] = min(closest[i], horizontal(s.pos, w))
        heights.append(s.height())
    done = sim.fly(200.0, until=lambda: not sim.armed, hook=track)
    reached = [m.seq for m in sim.replies("MISSION_ITEM_REACHED")]
    # Then it takes off by itself, passes each waypoint within the acceptance radius (NAV_ACC_RAD) at
    # 25 m, returns, lands at home and disarms
    assert done
    assert all(d <= sim.params["NAV_ACC_RAD"] for d in closest), closest
    assert max(heights) == pytest.approx(25.0, abs=1.0)
    assert reached == list(range(len(items)))
    assert horizontal(sim.truth_pos, sim.home) < 0.5 and abs(sim.height()) < 0.05
    flew_clean(sim)


def test_mission_raw_and_mission_import_examples_upload_far_missions(ready):
    # Given the mission_raw example's two waypoints 550 m from home (frame 3, acceptance 10 m), and
    # mission_import's QGC plan (a takeoff to 50 m, waypoints) with rally points
    sim = ready
    far = [mission_item(sim, i, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_WAYPOINT, 0, 10, 0, NAN,
                        int(47.40271757e7), int(lon * 1e7), 30.0, current=int(i == 0))
           for i, lon in enumerate((8.54285027, 8.54361892))]
    plan = [mission_item(sim, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN,
                         int(47.397763168426465e7), int(8.545600849401296e7), 50.0, current=1),
            mission_item(sim, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, NAN,
                         int(47.39871817095695e7), int(8.545497855290222e7), 50.0)]
    # When they are uploaded (geofence off, PX4's default)
    # Then both are accepted, and the rally point upload too
    assert sim.upload(far).type == M.MAV_MISSION_ACCEPTED
    assert sim.upload(plan).type == M.MAV_MISSION_ACCEPTED
    rally = [M.MAVLink_mission_item_int_message(1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_RALLY_POINT,
                                                0, 1, 0, 0, 0, 0, int(47.3977e7), int(8.5456e7), 10.0, 2)]
    mark = sim.send(M.MAVLink_mission_count_message(1, 1, 1, 2))
    sim.fly(0.05)
    assert [r.seq for r in sim.replies("MISSION_REQUEST_INT", mark)] == [0]
    mark = sim.send(rally[0])
    sim.fly(0.05)
    assert sim.replies("MISSION_ACK", mark)[-1].type == M.MAV_MISSION_ACCEPTED
    # And with a 100 m geofence set, the far mission is refused naming the fence
    sim.param_set("GF_MAX_HOR_DIST", 100.0)
    ack = sim.upload(far)
    assert ack.type == M.MAV_MISSION_INVALID_PARAM5_X
    assert any("GF_MAX_HOR_DIST" in t for t in sim.texts(sim.upload_mark))


def test_mavsdk4_mission_example_with_pause_and_resume(ready):
    # Given the mavsdk 4.x asyncio example: six waypoints 10 m up at 5 / 2 m/s, acceptance 1 m, gimbal and
    # camera items in between, uploaded, armed, started; paused (hold) at item 2 for 5 s, resumed, then
    # RTL once the mission is finished
    sim = ready
    pts = [(47.398170327054473, 8.5456490218639658, 5.0, False), (47.398241338125118, 8.5455360114574432, 2.0, True),
           (47.398139363821485, 8.5453846156597137, 5.0, True), (47.398058617228855, 8.5454618036746979, 2.0, False),
           (47.398100366082858, 8.5456969141960144, 5.0, False), (47.398001890458097, 8.5455576181411743, 5.0, False)]
    items, seq, wp_seq = [], 0, []
    for lat, lon, speed, through in pts:
        wp_seq.append(seq)
        items.append(mission_item(sim, seq, REL_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, 0.0 if through else 0.5, 1.0, 0.0,
                                  0.0, int(lat * 1e7), int(lon * 1e7), 10.0, current=int(seq == 0)))
        items.append(mission_item(sim, seq + 1, M.MAV_FRAME_MISSION, M.MAV_CMD_DO_CHANGE_SPEED, 1, speed, -1, 0))
        items.append(mission_item(sim, seq + 2, M.MAV_FRAME_MISSION, M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
                                  20.0, 60.0, NAN, NAN, 0, 0, 0.0))
        items.append(mission_item(sim, seq + 3, M.MAV_FRAME_MISSION, M.MAV_CMD_IMAGE_START_CAPTURE, 0, 0, 1, 0))
        seq += 4
    assert sim.upload(items).type == M.MAV_MISSION_ACCEPTED
    arm(sim)
    assert sim.set_mode(4, 4).result == OK
    assert sim.fly(60.0, until=lambda: sim.vehicle.missions.current_seq >= 2)
    assert sim.set_mode(4, 3).result == OK
    sim.fly(1.0)
    paused_at = sim.pos
    sim.fly(4.0)
    held = horizontal(sim.pos, paused_at)
    assert sim.set_mode(4, 4).result == OK
    wps = [local_of(sim, lat, lon) for lat, lon, _, _ in pts]
    closest = [math.inf] * len(wps)

    def track(s):
        for i, w in enumerate(wps):
            closest[i] = min(closest[i], horizontal(s.pos, w))
    assert sim.fly(120.0, until=lambda: sim.vehicle.navigator.mission_state() == 5, hook=track)
    sim.fly(2.0)
    last = sim.pos
    assert sim.set_mode(4, 5).result == OK
    assert sim.fly(90.0, until=lambda: not sim.armed)
    # Then the pause held the vehicle still, every later waypoint was passed within its 1 m radius, the
    # finished mission held at the last waypoint (not where its radius was entered), and the RTL landed home
    assert held < 0.3
    assert all(d <= 1.0 for d in closest[1:]), closest
    assert horizontal(last, wps[-1]) < 0.2
    assert horizontal(sim.truth_pos, sim.home) < 0.5 and abs(sim.height()) < 0.05
    flew_clean(sim)


# -- geofence -----------------------------------------------------------------------------------------

def fence_items(sim, lat0, lon0):
    """The geofence example: an inclusion polygon +-0.0001 deg around home, and a circle of radius 0 at
    (0, 0) that the example adds when no circle is wanted; as MAVSDK's geofence plugin sends them
    (MAV_FRAME_GLOBAL_INT, current = 1 on the first item, autocontinue 0, vertex count in param1)."""
    pts = [(lat0 - 1e-4, lon0 - 1e-4), (lat0 + 1e-4, lon0 - 1e-4), (lat0 + 1e-4, lon0 + 1e-4),
           (lat0 - 1e-4, lon0 + 1e-4)]
    items = [mission_item(sim, i, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 4, 0, 0, 0,
                          int(round(la * 1e7)), int(round(lo * 1e7)), 0.0, current=int(i == 0), mtype=1)
             for i, (la, lo) in enumerate(pts)]
    items.append(mission_item(sim, 4, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 0.0, 0, 0, 0, 0, 0,
                              0.0, mtype=1))
    return items


def upload_fence(sim, items):
    mark = sim.send(M.MAVLink_mission_count_message(1, 1, len(items), 1))
    for _ in range(len(items)):
        sim.fly(0.02)
        req = [r for r in sim.replies("MISSION_REQUEST_INT", mark)]
        if req:
            sim.send(items[req[-1].seq])
            mark = sim.mark()
    sim.fly(0.05)
    return sim.replies("MISSION_ACK", mark)


def test_geofence_example_fence_is_accepted_and_enforced(ready):
    # Given the example's fence uploaded (polygon around home, the empty circle MAVSDK adds)
    sim = ready
    lat0, lon0, _ = sim.commander.origin.to_global(*sim.home)
    acks = upload_fence(sim, fence_items(sim, lat0, lon0))
    assert acks and acks[-1].type == M.MAV_MISSION_ACCEPTED
    assert len(sim.vehicle.missions.items(1)) == 5
    arm(sim)
    takeoff(sim)
    assert sim.fly(10.0, until=lambda: sim.nav == "LOITER")
    # When a goto outside the polygon (30 m north) is asked for, then it is refused naming the fence
    x, y, alt = global_of(sim, 30.0, 0.0, sim.home[2] - 2.0)
    ack = sim.command_int(M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_INT, -1, 1, NAN, NAN, x, y, alt)
    assert ack.result == M.MAV_RESULT_DENIED
    # And when the vehicle is flown out of it in offboard (velocity north), GF_ACTION (2, hold) stops it
    ob = Offboard(sim)
    ob.set(vel_ned(3.0, 0.0, 0.0, 0.0))
    ob.start()
    mark = sim.mark()
    ob.sleep(8.0)
    assert any("Geofence violation" in t for t in sim.texts(mark))
    assert sim.nav == "LOITER"
    edge_n = sim.commander.origin.to_local(lat0 + 1e-4, lon0, 0.0)[0]
    assert sim.pos[0] < edge_n + 5.0  # stopped just past the edge (its braking distance), not 24 m on
    flew_clean(sim)


def test_geofence_is_checked_against_the_position_in_offboard_attitude(make_sim):
    # Given GF_MAX_VER_DIST 15 m and the offboard_attitude example's 70 % thrust climb
    sim = make_sim("ground", overrides={"GF_MAX_VER_DIST": 15.0})
    sim.fly(0.5)
    arm(sim)
    ob = Offboard(sim)
    ob.set(attitude(0.0, 0.0, 0.0, 0.0))
    ob.start()
    ob.set(attitude(0.0, 0.0, 0.0, 0.7))
    mark = sim.mark()
    heights = []
    ob.sleep(8.0, hook=lambda s: heights.append(s.height()))
    sim.fly(12.0, hook=lambda s: heights.append(s.height()))
    # Then the breach is seen and acted on (hold): the vehicle brakes (MPC_ACC_DOWN_MAX, MPC_JERK_AUTO)
    # from the speed it had at the ceiling to the hold point, without overshooting it, and holds there,
    # instead of climbing on (8 s at 70 % thrust would take it past 80 m)
    assert any("Geofence violation" in t and "GF_MAX_VER_DIST" in t for t in sim.texts(mark))
    assert sim.nav == "LOITER"
    hold_h = sim.home[2] - sim.core.bus.trajectory_setpoint.pos_ned_m[2]
    assert max(heights) < hold_h + 0.5 and sim.height() == pytest.approx(hold_h, abs=0.5)
    assert hold_h < 70.0
    flew_clean(sim)


# -- orbit ------------------------------------------------------------------------------------------

def test_do_orbit_example(ready):
    # Given the example: arm, takeoff, 10 s, do_orbit(radius 10 m, 2 m/s, front to the centre, centre
    # 54 m away, 10 m above home), 60 s, RTL
    sim = ready
    arm(sim)
    takeoff(sim)
    sim.fly(10.0)
    lat, lon = 47.398036222362471, 8.5450146439425509
    alt = home_amsl(sim) + 10.0
    ack = sim.command_int(M.MAV_CMD_DO_ORBIT, M.MAV_FRAME_GLOBAL_INT, 10.0, 2.0, 0, NAN,
                          int(lat * 1e7), int(lon * 1e7), alt)
    center = local_of(sim, lat, lon)
    samples = []

    def on_circle(s):
        if s.commander.modes["ORBIT"].phase == "orbit":
            st = s.state
            d = (st.pos_ned_m[0] - center[0], st.pos_ned_m[1] - center[1])
            to_center = math.atan2(-d[1], -d[0])
            samples.append((math.hypot(*d), math.hypot(*st.vel_ned_m_s[:2]), s.height(),
                            abs((st.yaw_rad - to_center + math.pi) % (2 * math.pi) - math.pi),
                            d[0] * st.vel_ned_m_s[1] - d[1] * st.vel_ned_m_s[0]))
    sim.fly(60.0, hook=on_circle)
    orbit_mode = sim.heartbeat().custom_mode
    assert sim.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == OK
    assert sim.fly(120.0, until=lambda: sim.commander.landed_state == M.MAV_LANDED_STATE_LANDING)
    # Then it is ACCEPTED and reported as POSCTL/ORBIT; once on the circle it stays on the 10 m radius at
    # 2 m/s, 10 m up, clockwise, facing the centre; and the RTL brings it home, where it starts landing
    assert ack.result == OK and orbit_mode == (3 << 16) | (1 << 24)
    assert len(samples) > 2000
    steady = samples[-2000:]  # the last 40 s: on the circle, past the speed ramp
    assert all(abs(r - 10.0) < 0.3 for r, *_ in steady)
    assert all(abs(v - 2.0) < 0.2 for _, v, *_ in steady)
    assert all(abs(h - 10.0) < 0.3 for _, _, h, *_ in steady)
    assert all(e < math.radians(10) for *_, e, _ in steady)
    assert all(cw > 0 for *_, cw in steady)  # r x v points down in NED: clockwise seen from above
    assert horizontal(sim.truth_pos, sim.home) < 0.5
    flew_clean(sim)


# -- offboard: position, position + velocity, velocity NED and body, attitude --------------------------

def test_offboard_position_ned_example(ready):
    # Given the example: arm on the ground, set_position_ned(0, 0, 0, 0), start; then (0, 0, -5, 0) 10 s,
    # (5, 0, -5, 90) 10 s, (5, 10, -5, 90) 15 s, (0, 10, 0, 180) 10 s, stop
    sim = ready
    arm(sim)
    ob = Offboard(sim)
    ob.set(pos_sp(0.0, 0.0, 0.0, 0.0))
    ob.start()
    ends = []
    for x, y, z, yaw, t in ((0, 0, -5, 0, 10), (5, 0, -5, 90, 10), (5, 10, -5, 90, 15), (0, 10, 0, 180, 10)):
        ob.set(pos_sp(x, y, z, yaw))
        ob.sleep(t)
        ends.append((sim.truth_pos, math.degrees(sim.state.yaw_rad)))
    assert sim.set_mode(4, 3).result == OK
    sim.fly(3.0)
    # Then it reached each setpoint and heading; the last one is at ground level (local z = 0), where it
    # lands, and the land detector disarms it
    for (pos, yaw), (x, y, z, h) in zip(ends[:3], ((0, 0, -5, 0), (5, 0, -5, 90), (5, 10, -5, 90))):
        assert math.dist(pos, (x, y, z)) < 0.1 and abs(yaw - h) < 2.0
    assert horizontal(ends[3][0], (0, 10)) < 0.1 and abs(abs(ends[3][1]) - 180) < 2.0
    assert not sim.armed and abs(sim.height()) < 0.05
    flew_clean(sim)


def test_offboard_position_velocity_ned_example(ready):
    # Given the example: set_position_velocity_ned((0, 0, -10), v (0, 0, -1)) 10 s, then ((50, 0, -10),
    # v (1, 0, 0)) 20 s, then land
    sim = ready
    arm(sim)
    ob = Offboard(sim)
    ob.set(pos_sp(0.0, 0.0, 0.0, 0.0))
    ob.start()
    ob.set(pos_sp(0.0, 0.0, -10.0, 0.0, POSITION_VELOCITY_NED, 0.0, 0.0, -1.0))
    ob.sleep(10.0)
    up = sim.truth_pos
    ob.set(pos_sp(50.0, 0.0, -10.0, 0.0, POSITION_VELOCITY_NED, 1.0, 0.0, 0.0))
    ob.sleep(20.0)
    far = sim.truth_pos
    land_and_wait(sim, 60.0)
    # Then it climbs to 10 m, flies towards x = 50 m (a position with a velocity feed-forward: the target
    # is the position, PX4 flies it at the position controller's speed), and lands. A position with a
    # velocity that never moves ends a little past it, as with PX4 (there by v / MPC_Z_P = 1 m)
    assert math.dist(up, (0.0, 0.0, -10.0)) < 1.0
    assert far[0] > 45.0 and abs(far[2] + 10.0) < 0.3
    flew_clean(sim)


def test_offboard_velocity_ned_example(ready):
    # Given the example: velocity NED setpoints with yaw: up 2 m/s, north 2 (face east), south 2 (face
    # west), west 2, east 2 (face east), stop (face south), down 1, each 4 s (2 s for the stop)
    sim = ready
    arm(sim)
    takeoff(sim)
    assert sim.fly(10.0, until=lambda: sim.nav == "LOITER")
    ob = Offboard(sim)
    ob.set(vel_ned(0.0, 0.0, 0.0, 0.0))
    ob.start()
    seen = []
    for v, yaw, t in (((0, 0, -2), 0, 4), ((2, 0, 0), 90, 4), ((-2, 0, 0), 270, 4), ((0, -2, 0), 90, 4),
                      ((0, 2, 0), 90, 4), ((0, 0, 0), 180, 2), ((0, 0, 1), 0, 4)):
        ob.set(vel_ned(*v, yaw))
        ob.sleep(t)
        seen.append((sim.state.vel_ned_m_s, math.degrees(sim.state.yaw_rad) % 360))
    assert sim.set_mode(4, 3).result == OK
    # Then each velocity and heading is flown by the end of its segment
    for (vel, _), v in zip(seen, ((0, 0, -2), (2, 0, 0), (-2, 0, 0), (0, -2, 0), (0, 2, 0), (0, 0, 0), (0, 0, 1))):
        assert math.dist(vel, v) < 0.15
    # (the 90 deg turn of the 2 s stop takes those 2 s at MC_YAW_ACC_MAX: it is still settling)
    for (_, yaw), h, tol in zip(seen[1:6], (90, 270, 90, 90, 180), (3, 3, 3, 3, 6)):
        assert abs((yaw - h + 180) % 360 - 180) < tol
    flew_clean(sim)


def test_offboard_velocity_body_example_flies_circles(ready):
    # Given the example: body velocities with yaw rates: climb 1 m/s turning 60 deg/s clockwise 5 s, back
    # -60 deg/s 5 s, stop 2 s, "fly a circle" 5 m/s forward at 30 deg/s 15 s, stop 5 s, "fly a circle
    # sideways" 5 m/s left at 30 deg/s 15 s, stop 8 s
    sim = ready
    arm(sim)
    takeoff(sim)
    assert sim.fly(10.0, until=lambda: sim.nav == "LOITER")
    ob = Offboard(sim)
    ob.set(vel_body(0.0, 0.0, 0.0, 0.0))
    ob.start()
    ob.set(vel_body(0.0, 0.0, -1.0, 60.0))
    rates = []
    ob.sleep(5.0, hook=lambda s: rates.append((s.state.omega_frd_rad_s[2], s.state.vel_ned_m_s[2])))
    ob.set(vel_body(0.0, 0.0, 0.0, -60.0))
    ob.sleep(5.0)
    ob.set(vel_body(0.0, 0.0, 0.0, 0.0))
    ob.sleep(2.0)
    circles = {}
    for name, fwd, right in (("forward", 5.0, 0.0), ("sideways", 0.0, -5.0)):
        ob.set(vel_body(fwd, right, 0.0, 30.0))
        track = []
        ob.sleep(15.0, hook=lambda s: track.append(s.pos))
        circles[name] = track
        ob.set(vel_body(0.0, 0.0, 0.0, 0.0))
        ob.sleep(5.0)
    # Then it turned at the commanded 60 deg/s (reached within MC_YAW_ACC_MAX's ramp, a transient
    # overshoot below a fifth) while climbing at 1 m/s, and each "circle" is one: 5 m/s at 30 deg/s is a
    # radius of 9.5 m (v / omega), flown round a fixed centre (not a straight line)
    last_2s = rates[-100:]
    assert sum(r for r, _ in last_2s) / len(last_2s) == pytest.approx(math.radians(60), abs=math.radians(2))
    assert sum(vz for _, vz in last_2s) / len(last_2s) == pytest.approx(-1.0, abs=0.1)
    assert max(r for r, _ in rates) < 1.2 * math.radians(60)
    r_expected = 5.0 / math.radians(30)
    for name, track in circles.items():
        steady = track[len(track) // 3:]
        xs, ys = [p[0] for p in steady], [p[1] for p in steady]
        cx, cy = (max(xs) + min(xs)) / 2, (max(ys) + min(ys)) / 2
        radii = [math.hypot(x - cx, y - cy) for x, y in zip(xs, ys)]
        assert max(xs) - min(xs) < 2.5 * r_expected, name
        assert sum(radii) / len(radii) == pytest.approx(r_expected, rel=0.15), name
    flew_clean(sim)


def test_offboard_attitude_example(ready):
    # Given the example: set_attitude(0, 0, 0, 0), start; 70 % thrust 2 s; roll 30 deg at 60 % 2 s; roll
    # -30 deg at 60 % 2 s; level at 60 % 2 s; stop; land
    sim = ready
    arm(sim)
    ob = Offboard(sim)
    ob.set(attitude(0.0, 0.0, 0.0, 0.0))
    ob.start()
    rolls = {}
    for name, roll, thrust in (("up", 0.0, 0.7), ("right", 30.0, 0.6), ("left", -30.0, 0.6), ("level", 0.0, 0.6)):
        ob.set(attitude(roll, 0.0, 0.0, thrust))
        ob.sleep(2.0)
        rolls[name] = math.degrees(sim.state.roll_rad)
    assert sim.set_mode(4, 3).result == OK
    sim.fly(10.0)
    held = sim.state.vel_ned_m_s
    assert sim.command(M.MAV_CMD_NAV_LAND).result == OK
    sim.fly(5.0)
    # Then it climbed and flew each attitude: +30 deg, -30 deg, level; then braked to a hold and, told to
    # land (from about 90 m: the rest of the descent is the takeoff_and_land test's), descends at
    # MPC_Z_V_AUTO_DN
    assert math.hypot(*held) < 0.3
    assert sim.state.vel_ned_m_s[2] == pytest.approx(sim.params["MPC_Z_V_AUTO_DN"], abs=0.1)
    assert rolls["right"] == pytest.approx(30.0, abs=2.0)
    assert rolls["left"] == pytest.approx(-30.0, abs=2.0)
    assert abs(rolls["level"]) < 2.0
    flew_clean(sim)


# -- manual control ---------------------------------------------------------------------------------

def manual(sim, pitch, roll, throttle, yaw):
    """MAVSDK's set_manual_control_input(x = pitch, y = roll, z = throttle 0..1, r = yaw)."""
    sim.send(M.MAVLink_manual_control_message(1, int(pitch * 1000), int(roll * 1000), int(throttle * 1000),
                                              int(yaw * 1000), 0))


def test_manual_control_example_then_rc_loss_returns(ready):
    # Given the example: one centred input, arm, takeoff, 5 s, centred input, start_position_control
    # (DO_SET_MODE POSCTL), then a random input from its table every 0.1 s (seeded here); and the script
    # ends after 30 s (the example runs until Ctrl-C)
    sim = ready
    table = [(0, 0, 0.5, 0), (-1, 0, 0.5, 0), (1, 0, 0.5, 0), (0, -1, 0.5, 0), (0, 1, 0.5, 0), (0, 0, 0.5, -1),
             (0, 0, 0.5, 1), (0, 0, 1, 0), (0, 0, 0, 0)]
    manual(sim, 0, 0, 0.5, 0)
    arm(sim)
    takeoff(sim)
    navs = set()
    sim.fly(5.0, hook=lambda s: navs.add(s.nav))
    manual(sim, 0, 0, 0.5, 0)
    ack = sim.set_mode(3, 0)
    # (the input stopped after arming: RC loss COM_RC_LOSS_T later; as PX4 the vehicle holds for
    # COM_FAIL_ACT_T before it would return, and the example's POSCTL 5 s later cancels the return)
    assert navs <= {"TAKEOFF", "LOITER"}, navs
    rng = random.Random(8)
    for _ in range(300):
        roll, pitch, throttle, yaw = table[rng.randrange(len(table))]
        manual(sim, pitch, roll, throttle, yaw)
        sim.fly(0.1)
    in_posctl = sim.nav
    mark = sim.mark()
    assert sim.fly(120.0, until=lambda: not sim.armed)
    # Then POSCTL is accepted and flown with the sticks, and when the input stops, COM_RC_LOSS_T later the
    # RC-loss failsafe (NAV_RCL_ACT 2: return) brings the vehicle home, where it lands
    assert ack.result == OK and in_posctl == "POSCTL"
    texts = sim.texts(mark)
    assert "Manual control lost" in texts and any("returning" in t for t in texts)
    assert horizontal(sim.truth_pos, sim.home) < 0.5
    flew_clean(sim)


@pytest.mark.parametrize("mode, main", [("ALTCTL", 2), ("STABILIZED", 7)])
def test_manual_control_sticks_in_altitude_and_stabilized_modes(flying_sim, mode, main):
    # Given a hovering vehicle with centred sticks streamed at 10 Hz
    sim = flying_sim
    manual(sim, 0, 0, 0.5, 0)
    assert sim.set_mode(main, 0).result == OK
    for _ in range(10):
        manual(sim, 0, 0, 0.5, 0)
        sim.fly(0.1)
    h0 = sim.height()
    # When the pitch stick is pushed half forward for 2 s
    pitches = []
    for _ in range(20):
        manual(sim, 0.5, 0, 0.5, 0)
        sim.fly(0.1, hook=lambda s: pitches.append(math.degrees(s.state.pitch_rad)))
    # Then the vehicle pitches nose down (towards MPC_MAN_TILT_MAX with the stick's expo) and accelerates
    # forward, keeping its height (ALTCTL) or roughly so (STABILIZED, throttle at hover thrust)
    assert min(pitches) < -3.0 and min(pitches) > -sim.params["MPC_MAN_TILT_MAX"] - 1
    assert sim.state.vel_ned_m_s[0] > 1.0
    assert abs(sim.height() - h0) < (0.3 if mode == "ALTCTL" else 1.5)
    flew_clean(sim)


# -- follow me ---------------------------------------------------------------------------------------

def follow_target(sim, lat, lon, alt, vel=(0.0, 0.0, 0.0)):
    return M.MAVLink_follow_target_message(0, 1, int(lat * 1e7), int(lon * 1e7), alt, list(vel), [NAN] * 3,
                                           [1.0, NAN, NAN, NAN], [NAN] * 3, [NAN] * 3, 0)


def test_follow_me_example(ready):
    # Given the example: FollowMe config (height 8 m, distance 2 m, responsiveness 0.02, altitude mode
    # TARGET_GPS (2), max velocity 10, angle 0) set as PX4 parameters, arm, takeoff, 8 s, start (AUTO
    # FOLLOW_TARGET), 8 s, then the target at three fake locations 2 s each (MAVSDK repeats the last one at
    # 1 Hz), stop (hold), 5 s, land
    sim = ready
    for name, value in (("FLW_TGT_HT", 8.0), ("FLW_TGT_DST", 2.0), ("FLW_TGT_RS", 0.02), ("FLW_TGT_FA", 0.0),
                        ("FLW_TGT_MAX_VEL", 10.0)):
        sim.param_set(name, value)
    sim.param_set("FLW_TGT_ALT_M", 2, M.MAV_PARAM_TYPE_INT32)
    assert sim.params["FLW_TGT_ALT_M"] == 2 and sim.params["FLW_TGT_DST"] == 2.0
    arm(sim)
    takeoff(sim)
    sim.fly(8.0)
    ack = sim.set_mode(4, 8)
    sim.fly(8.0)
    for lat, lon in ZURICH_WP + [ZURICH_WP[-1]] * 10:
        sim.send(follow_target(sim, lat, lon, 480.0))
        sim.fly(2.0)
    target = local_of(sim, *ZURICH_WP[-1], 480.0)
    dist = horizontal(sim.pos, target)
    height_above_home = sim.height()
    facing = math.atan2(target[1] - sim.pos[1], target[0] - sim.pos[0])
    yaw_error = abs((sim.state.yaw_rad - facing + math.pi) % (2 * math.pi) - math.pi)
    assert sim.set_mode(4, 3).result == OK
    sim.fly(5.0)
    land_and_wait(sim, 60.0)
    # Then the mode is accepted; the vehicle ends FLW_TGT_DST from the last target location, facing it, at
    # FLW_TGT_HT above the target's altitude (480 m AMSL + 8 = home level here), kept up at FLW_TGT_MIN_ALT
    # above home, and lands afterwards
    assert ack.result == OK
    assert dist == pytest.approx(2.0, abs=0.5)
    assert height_above_home == pytest.approx(sim.params["FLW_TGT_MIN_ALT"], abs=0.3)
    assert yaw_error < math.radians(10)
    flew_clean(sim)
