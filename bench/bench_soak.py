"""Benchmark: a soak of the two processes in lockstep, flying missions in a loop for a simulated hour.

    python bench/bench_soak.py [--sim-minutes 60] [--instance I]

Each loop uploads and starts a mission (takeoff to 2 m, two body waypoints, an end-effector
waypoint, land); the vehicle lands and disarms by itself (COM_DISARM_LAND) and the next loop
starts. Every simulated minute it prints the resident memory (VmRSS) of the plant and of the
autopilot; at the end the slope of each (least squares over the minutes after the first five,
which hold the start-up allocations), in MB per simulated hour, against the 5 MB/h target.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from _stack import Stack  # noqa: E402

from mavlink_dialect import mavlink as M  # noqa: E402

REL = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
EE_WAYPOINT = M.MAV_CMD_NAV_END_EFFECTOR_WAYPOINT
WP = (0.0, 0.2, 0.0, math.nan)  # hold s, acceptance m, -, yaw


UPLOAD_ATTEMPTS = 5

def mission(lat_e7: int, lon_e7: int) -> list:
    """As MAVSDK uploads one: global frame, altitudes above home; offsets north in metres."""
    def north(m: float) -> int:
        return lat_e7 + int(round(m / 111_195.0 * 1e7))
    return [
        (M.MAV_CMD_NAV_TAKEOFF, REL, (0.0, 0.0, 0.0, math.nan), lat_e7, lon_e7, 2.0),
        (M.MAV_CMD_NAV_WAYPOINT, REL, WP, north(2.0), lon_e7, 2.0),
        (EE_WAYPOINT, REL, (2.0, 0.01, 0.0, math.nan), north(2.28), lon_e7, 1.9),
        (M.MAV_CMD_NAV_WAYPOINT, REL, WP, lat_e7, lon_e7, 2.0),
        (M.MAV_CMD_NAV_LAND, REL, (0.0, 0.0, 0.0, math.nan), lat_e7, lon_e7, 0.0),
    ]


def slope_mb_per_h(minutes: list[float], mb: list[float], skip_min: float = 5.0) -> float:
    t = np.array(minutes)
    y = np.array(mb)
    keep = t >= skip_min
    if keep.sum() < 3:
        return math.nan
    return float(np.polyfit(t[keep], y[keep], 1)[0] * 60.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-minutes", type=float, default=60.0)
    ap.add_argument("--instance", type=int, default=2)
    ap.add_argument("--verbose", action="store_true", help="print the vehicle's STATUSTEXTs at the end")
    a = ap.parse_args()
    rows: list[tuple[float, float, float]] = []
    loops = 0
    upload_retries = 0
    t_wall0 = time.perf_counter()
    with Stack(a.instance, lockstep_max=True, autopilot_args=["--speed-factor", "30"]) as st:
        gs = st.ground()
        if gs.wait("HEARTBEAT", 60.0) is None:
            raise SystemExit("no heartbeat from the vehicle")
        gs.wait("LOCAL_POSITION_NED", 30.0)
        home = gs.wait("GLOBAL_POSITION_INT", 30.0)
        plan = mission(home.lat, home.lon)
        next_minute = 0.0
        sim_min = 0.0
        print(f"{'sim min':>7s} {'loops':>5s} {'plant MB':>9s} {'autopilot MB':>12s}")
        while sim_min < a.sim_minutes:
            if not all(st.alive().values()):
                print(f"a process exited: {st.alive()}")
                break
            hb = gs.last.get("HEARTBEAT")
            armed = hb is not None and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
            if not armed:
                # A client behind on the API link's ~2800 msg/s (a loaded machine) can answer a mission
                # request after the vehicle's retries ran out: it abandons the upload ("Operation timeout"),
                # as PX4 does. Its timeouts follow --speed-factor (30 here, Vehicle.scale_failsafe_timeouts),
                # so that is rare; retried as a ground station would, counted and printed, not hidden.
                for _attempt in range(UPLOAD_ATTEMPTS):
                    if gs.upload_mission(plan) == M.MAV_MISSION_ACCEPTED:
                        break
                    upload_retries += 1
                    gs.recv(0.5)
                else:
                    raise SystemExit(f"mission refused {UPLOAD_ATTEMPTS} times in a row: {gs.texts[-3:]}")
                res = gs.command(M.MAV_CMD_MISSION_START, 0, 0)
                if res == M.MAV_RESULT_ACCEPTED:
                    loops += 1
                    gs.wait("HEARTBEAT", 10.0, lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
                else:
                    time.sleep(0.5)
            m = gs.recv(0.5)
            pos = gs.last.get("LOCAL_POSITION_NED")
            if pos is not None:
                sim_min = pos.time_boot_ms / 60000.0
            if sim_min >= next_minute:
                rss = st.rss_mb()
                rows.append((sim_min, rss["plant"], rss["autopilot"]))
                print(f"{sim_min:7.1f} {loops:5d} {rss['plant']:9.1f} {rss['autopilot']:12.1f}", flush=True)
                next_minute += 1.0
            del m
        alive, tracebacks = st.alive(), st.tracebacks()
        if a.verbose:
            print("\n".join(gs.texts))
    wall = time.perf_counter() - t_wall0
    minutes = [r[0] for r in rows]
    sp = slope_mb_per_h(minutes, [r[1] for r in rows])
    sa = slope_mb_per_h(minutes, [r[2] for r in rows])
    print(f"{sim_min:.1f} simulated minutes in {wall / 60:.1f} wall minutes, {loops} mission loops "
          f"({upload_retries} uploads timed out by the vehicle and retried); "
          f"processes alive {alive}; tracebacks {tracebacks}")
    print(f"RSS slope (least squares after minute 5): plant {sp:+.2f} MB/h, autopilot {sa:+.2f} MB/h "
          f"(target < 5 MB/h): {'PASS' if max(sp, sa) < 5 and all(alive.values()) else 'FAIL'}")


if __name__ == "__main__":
    main()
