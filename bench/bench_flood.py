"""Benchmark: a flood of ground frames against a hovering vehicle in lockstep, side by side with
the same hover unflooded.

    python bench/bench_flood.py [--rate 20000] [--window-s 60] [--instance I]

The vehicle takes off to 2 m (amv-plant + amv-autopilot, --lockstep-max) and hovers; three
windows of the same sensor-time length follow (`--window-s` of the vehicle's clock, so the hover
errors compare like with like): unflooded, flooded, unflooded. The flood (a separate process)
sends `--rate` frames per second, split over both ground ports: HEARTBEATs and PINGs of a second
ground station, PARAM_REQUEST_READs, REQUEST_MESSAGE commands and damaged frames. For each window
it prints the lockstep speed (sensor seconds per wall second, from LOCAL_POSITION_NED time stamps)
and the hover error (largest distance from the window's first position), and the flooded window's
ratios to the mean of the unflooded ones against the 20 % target. The measuring side reads only
LOCAL_POSITION_NED off its socket (`_stack.local_positions`), so the vehicle's answers to the flood
do not cost the measurement the CPU it measures.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import socket
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _fuzz import FrameFuzzer  # noqa: E402
from _stack import Stack, hover_error_m  # noqa: E402

from mavlink_dialect import Codec, mavlink as M  # noqa: E402


def flood_frames(sysid: int, n: int = 2000, seed: int = 3) -> list[bytes]:
    c = Codec(246, 191)
    fz = FrameFuzzer(seed)
    frames = []
    for k in range(n):
        r = k % 10
        if r < 4:
            m = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
        elif r < 6:
            m = M.MAVLink_ping_message(k, k, 0, 0)
        elif r < 8:
            m = M.MAVLink_param_request_read_message(sysid, 1, b"POS_X_P", -1)
        elif r < 9:
            m = M.MAVLink_command_long_message(sysid, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                               M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
        else:
            b = bytearray(c.pack(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)))
            b[fz.rng.randrange(len(b))] ^= 0x55
            frames.append(bytes(b))
            continue
        frames.append(c.pack(m))
    return frames


def flood(ports: tuple[int, ...], rate_hz: float, sysid: int, stop, counter) -> None:
    frames = flood_frames(sysid)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    t0 = time.perf_counter()
    k = 0
    batch = 50
    while not stop.is_set():
        for j in range(batch):
            f = frames[(k + j) % len(frames)]
            try:
                s.sendto(f, ("127.0.0.1", ports[(k + j) % len(ports)]))
            except OSError:
                pass
        k += batch
        due = t0 + k / rate_hz
        delay = due - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
    counter.value = k
    s.close()


def window(gs, sensor_s: float):
    """(lockstep speed, hover error m, samples) over `sensor_s` seconds of the vehicle's clock."""
    samples, wall = gs.positions_raw(sensor_s)
    if len(samples) < 2:
        return 0.0, float("nan"), samples
    return (samples[-1][0] - samples[0][0]) / wall, hover_error_m(samples), samples


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=20000.0, help="flood frames per second (both ports together)")
    ap.add_argument("--window-s", type=float, default=60.0, help="sensor seconds per window")
    ap.add_argument("--instance", type=int, default=2)
    a = ap.parse_args()
    with Stack(a.instance, lockstep_max=True, autopilot_args=["--speed-factor", "30"]) as st:
        gs = st.ground()
        gs.take_off(2.0)
        window(gs, 10.0)  # settle
        rows = []
        for name in ("unflooded", "flooded", "unflooded"):
            proc = None
            if name == "flooded":
                stop, counter = mp.Event(), mp.Value("q", 0)
                proc = mp.Process(target=flood, args=((14580 + a.instance, 18570 + a.instance), a.rate, gs.sysid,
                                                      stop, counter))
                proc.start()
            w0 = time.perf_counter()
            speed, err, _ = window(gs, a.window_s)
            wall = time.perf_counter() - w0
            sent = 0
            if proc is not None:
                stop.set()
                proc.join()
                sent = counter.value
            rows.append((name, speed, err, sent / wall))
        alive, tracebacks = st.alive(), st.tracebacks()
    print(f"{'window':10s} {'lockstep x':>10s} {'hover err mm':>12s} {'frames/s':>9s}")
    for name, speed, err, rate in rows:
        print(f"{name:10s} {speed:10.2f} {err * 1e3:12.2f} {rate:9.0f}")
    base_speed = (rows[0][1] + rows[2][1]) / 2
    base_err = (rows[0][2] + rows[2][2]) / 2
    rs, re_ = rows[1][1] / base_speed, rows[1][2] / base_err
    ok = rs >= 0.8 and re_ <= 1.2 and all(alive.values())
    print(f"flooded / unflooded: lockstep speed {rs:.2f}, hover error {re_:.2f} (target within 20 %); "
          f"alive {alive}; tracebacks {tracebacks}: {'PASS' if ok else 'FAIL'}")


if __name__ == "__main__":
    main()
