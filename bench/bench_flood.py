"""Benchmark: a flood of ground frames against a hovering vehicle in lockstep, side by side with
the same hover unflooded, and where the flooded run's time goes.

    python bench/bench_flood.py [--rate 20000] [--window-s 30] [--reps 3] [--instance I]
                                [--lockstep-wait adaptive|spin|block] [--third flood|busy|none]
                                [--profile FILE]

The vehicle takes off to 2 m (amv-plant + amv-autopilot, --lockstep-max) and hovers; then
2 * reps + 1 windows of the same sensor-time length alternate unflooded, flooded, unflooded, ...
(`--window-s` of the vehicle's clock, so the hover errors compare like with like). Each flooded
window is compared with the mean of its two unflooded neighbours (seconds apart, so a change in
the machine's load shows in both); the summary gives the median ratio and its spread (min..max).

The flood is a separate process sending `--rate` frames per second, split over both ground
ports: HEARTBEATs and PINGs of a second ground station, PARAM_REQUEST_READs, REQUEST_MESSAGE
commands and damaged frames. A real flood comes from another machine, so the flooder is made as
cheap as Python allows (frames built beforehand, one connected socket per port, a batch of
`send` calls between sleeps); its achieved rate and its CPU share are printed so a reader sees
what this machine paid for it. `--third busy` replaces it by a busy loop (what any third process
running flat out costs the lockstep pair on this machine), `--third none` measures the noise.

Per window it prints the lockstep speed (sensor seconds per wall second, from LOCAL_POSITION_NED
time stamps), the hover error (largest distance from the window's first position), the frames
sent per second, how many the kernel dropped at the autopilot's ground sockets (the receive
budget left them there: autopilot/main.py RxBudget) and how many the autopilot read, and the CPU
share (% of one core, /proc/PID/stat) of the plant, the autopilot, the flooder, this measuring
process and everything else on the machine. The measuring side reads only LOCAL_POSITION_NED off
its socket (`_stack.local_positions`), so the vehicle's answers to the flood do not cost the
measurement the CPU it measures. `--profile FILE` runs the autopilot under cProfile (the speeds
it prints are then cProfile's, not the vehicle's).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import socket
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _fuzz import FrameFuzzer  # noqa: E402
from _stack import Stack, hover_error_m  # noqa: E402

from mavlink_dialect import Codec, mavlink as M  # noqa: E402

TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")
FLOOD_BATCH = 500  # frames sent between two sleeps of the flooder


def flood_frames(sysid: int, n: int = 2000, seed: int = 3, mix: str = "mixed") -> list[bytes]:
    c = Codec(246, 191)
    fz = FrameFuzzer(seed)
    frames = []
    for k in range(n):
        r = k % 10 if mix == "mixed" else 0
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


def flood(ports: tuple[int, ...], rate_hz: float, sysid: int, stop, counter, mix: str = "mixed") -> None:
    """Send `rate_hz` frames a second, alternating over `ports`, until `stop`; the count of frames
    sent ends in `counter`. No Python work per frame beyond the bound `send` call: the batches
    are (send, frame) pairs built here, before the first frame goes."""
    frames = flood_frames(sysid, mix=mix)
    socks = []
    for p in ports:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.connect(("127.0.0.1", p))
        socks.append(s)
    pairs = [(socks[k % len(socks)].send, f) for k, f in enumerate(frames)]
    batches = [pairs[i:i + FLOOD_BATCH] for i in range(0, len(pairs) - FLOOD_BATCH + 1, FLOOD_BATCH)]
    t0 = time.perf_counter()
    sent = 0
    b = 0
    perf, sleep = time.perf_counter, time.sleep
    while not stop.is_set():
        try:
            for send, f in batches[b]:
                send(f)
        except OSError:
            pass  # ICMP port unreachable on a connected socket: the batch's rest is lost, counted as sent
        b = (b + 1) % len(batches)
        sent += FLOOD_BATCH
        delay = t0 + sent / rate_hz - perf()
        if delay > 0:
            sleep(delay)
    counter.value = sent
    for s in socks:
        s.close()


def busy(stop, counter) -> None:
    while not stop.is_set():
        for _ in range(10000):
            pass


def cpu_s(pid: int) -> float:
    """utime + stime of a process, seconds (0 if it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) * TICK_S


def sched(pid: int) -> tuple[float, int]:
    """(seconds the process's main thread waited runnable for a CPU, involuntary context switches)."""
    try:
        wait_ns = int(Path(f"/proc/{pid}/schedstat").read_text().split()[1])
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return 0.0, 0
    nv = int(status.rsplit("nonvoluntary_ctxt_switches:", 1)[1].split()[0])
    return wait_ns * 1e-9, nv


def machine_busy_s() -> tuple[float, float]:
    """CPU seconds spent on all CPUs by everything (not idle, not iowait, not steal), and of that in
    softirq (where the kernel's loopback delivery runs when it is not charged to the sender)."""
    v = [int(x) for x in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    return (sum(v[:7]) - v[3] - v[4]) * TICK_S, v[6] * TICK_S


def udp_drops(ports: tuple[int, ...]) -> tuple[int, int]:
    """(kernel drops, bytes queued) summed over the UDP sockets bound to `ports`."""
    want = {f"{p:04X}" for p in ports}
    drops = queued = 0
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        f = line.split()
        if f[1].rsplit(":", 1)[1] in want:
            queued += int(f[4].split(":")[1], 16)
            drops += int(f[-1])
    return drops, queued


class Meter:
    """CPU of named processes, the machine's total, and the ground sockets' drops over a window."""

    def __init__(self, pids: dict[str, int], ports: tuple[int, ...]):
        self.pids, self.ports = pids, ports

    def snap(self):
        return (time.perf_counter(), {n: cpu_s(p) for n, p in self.pids.items()}, machine_busy_s(),
                udp_drops(self.ports), {n: sched(p) for n, p in self.pids.items()})

    def diff(self, a, b) -> dict:
        wall = b[0] - a[0]
        cpu = {n: (b[1][n] - a[1].get(n, 0.0)) / wall * 100 for n in b[1]}
        ours = sum(b[1][n] - a[1].get(n, 0.0) for n in b[1])
        cpu["softirq"] = (b[2][1] - a[2][1]) / wall * 100
        cpu["others"] = max(0.0, (b[2][0] - a[2][0] - ours) / wall * 100 - cpu["softirq"])
        rq = {n: (b[4][n][0] - a[4][n][0]) / wall * 1e3 for n in ("plant", "autopilot")}
        nv = {n: (b[4][n][1] - a[4][n][1]) / wall for n in ("plant", "autopilot")}
        return {"wall": wall, "cpu": cpu, "dropped": b[3][0] - a[3][0], "queued": b[3][1], "rq": rq, "nv": nv}


def window(gs, sensor_s: float):
    """(lockstep speed, hover error m) over `sensor_s` seconds of the vehicle's clock."""
    samples, wall = gs.positions_raw(sensor_s)
    if len(samples) < 2:
        return 0.0, float("nan")
    return (samples[-1][0] - samples[0][0]) / wall, hover_error_m(samples)


def spread(xs: list[float]) -> str:
    return f"{statistics.median(xs):.2f} ({min(xs):.2f}..{max(xs):.2f})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=20000.0, help="flood frames per second (both ports together)")
    ap.add_argument("--window-s", type=float, default=30.0, help="sensor seconds per window")
    ap.add_argument("--reps", type=int, default=3, help="flooded windows (each between two unflooded ones)")
    ap.add_argument("--instance", type=int, default=2)
    ap.add_argument("--lockstep-wait", default=None, help="both processes' --lockstep-wait (default: theirs)")
    ap.add_argument("--third", choices=("flood", "busy", "none"), default="flood",
                    help="what runs in the loaded windows")
    ap.add_argument("--frames", choices=("mixed", "heartbeat"), default="mixed",
                    help="the flood's frames: the mix above, or HEARTBEATs only (nothing to answer)")
    ap.add_argument("--profile", type=Path, default=None, help="run the autopilot under cProfile, stats here")
    a = ap.parse_args()
    if a.reps < 1 or not a.window_s > 0 or not a.rate > 0:
        ap.error("--reps >= 1, --window-s > 0 and --rate > 0")
    wait = ["--lockstep-wait", a.lockstep_wait] if a.lockstep_wait else []
    ports = (14580 + a.instance, 18570 + a.instance)
    stack = Stack(a.instance, lockstep_max=True, plant_args=wait,
                  autopilot_args=["--speed-factor", "30", *wait],
                  autopilot_prefix=["-m", "cProfile", "-o", str(a.profile)] if a.profile else ())
    with stack as st:
        gs = st.ground()
        gs.take_off(2.0)
        window(gs, 5.0)  # settle
        pids = {"plant": st.procs["plant"].pid, "autopilot": st.procs["autopilot"].pid, "bench": os.getpid()}
        rows = []
        for k in range(2 * a.reps + 1):
            loaded = k % 2 == 1
            proc = None
            stop, counter = mp.Event(), mp.Value("q", 0)
            if loaded and a.third == "flood":
                proc = mp.Process(target=flood, args=(ports, a.rate, gs.sysid, stop, counter, a.frames))
            elif loaded and a.third == "busy":
                proc = mp.Process(target=busy, args=(stop, counter))
            meter = Meter({**pids, **({"flooder": 0} if proc is None else {})}, ports)
            if proc is not None:
                proc.start()
                meter = Meter({**pids, "flooder": proc.pid}, ports)
            s0 = meter.snap()
            speed, err = window(gs, a.window_s)
            s1 = meter.snap()
            if proc is not None:
                stop.set()
                proc.join()
            d = meter.diff(s0, s1)
            sent = counter.value
            rows.append({"name": (a.third if loaded else "unloaded") if a.third != "flood" else
                         ("flooded" if loaded else "unflooded"), "loaded": loaded, "speed": speed, "err": err,
                         "sent_hz": sent / d["wall"], "drop_hz": d["dropped"] / d["wall"],
                         "read_hz": max(0.0, sent - d["dropped"]) / d["wall"], **d})
        alive, tracebacks = st.alive(), st.tracebacks()
    logs = st.logs()
    cpu_names = ("plant", "autopilot", "flooder", "bench", "softirq", "others")
    print(f"lockstep wait {a.lockstep_wait or 'default'}; loaded windows: {a.third}"
          + (f" at {a.rate:.0f} frames/s ({a.frames})" if a.third == "flood" else "")
          + f"; {a.window_s:g} sensor s a window")
    print(f"{'':10s} {'lockstep':>8s} {'hover':>6s} {'ground frames/s':^23s}  {'CPU % of one core (2 cores: 200 %)':^59s}"
          f"  {'ms/s runnable':^13s} {'preempted/s':^13s}")
    print(f"{'window':10s} {'x':>8s} {'mm':>6s} {'sent':>7s} {'dropped':>7s} {'read':>7s}  "
          + " ".join(f"{n:>9s}" for n in cpu_names) + f"  {'plant':>6s} {'ap':>6s} {'plant':>6s} {'ap':>6s}")
    for r in rows:
        print(f"{r['name']:10s} {r['speed']:8.2f} {r['err'] * 1e3:6.2f} {r['sent_hz']:7.0f} {r['drop_hz']:7.0f} "
              f"{r['read_hz']:7.0f}  " + " ".join(f"{r['cpu'][n]:9.1f}" for n in cpu_names)
              + f"  {r['rq']['plant']:6.1f} {r['rq']['autopilot']:6.1f} {r['nv']['plant']:6.0f} {r['nv']['autopilot']:6.0f}")
    speed_r, err_r = [], []
    for k in range(1, len(rows), 2):
        base = [rows[k - 1], rows[k + 1]]
        speed_r.append(rows[k]["speed"] / statistics.mean(b["speed"] for b in base))
        err_r.append(rows[k]["err"] / statistics.mean(b["err"] for b in base))
    for line in logs["autopilot"].splitlines():
        if "ground link" in line and "messages" in line:
            print(line.strip())
    ok = statistics.median(speed_r) >= 0.8 and statistics.median(err_r) <= 1.2 and all(alive.values())
    print(f"loaded / unloaded neighbours over {a.reps} repetitions, median (min..max): lockstep speed "
          f"{spread(speed_r)}, hover error {spread(err_r)} (target: medians, speed >= 0.80, error <= 1.20); "
          f"alive {alive}; tracebacks {tracebacks}: {'PASS' if ok else 'FAIL'}")


if __name__ == "__main__":
    main()
