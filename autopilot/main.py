"""`amv-autopilot`: the onboard process. Flight core behind a simulator (HIL) link.

    amv-autopilot [--sim tcp:127.0.0.1:4560 | --sensors URI] [--instance I] [--gains paper|tuned]
                  [--state estimated|truth] [--aid mocap|gps] [--set NAME=VALUE ...]
                  [--scenario FILE] [--duration S] [--record FILE]
                  [--signing-key-file FILE] [--unsigned-link api|gcs [--force-unsigned-link]]
                  [--bind [LINK=]HOST ...] [--role onboard|fc] [--ground-links api,gcs,onboard]

It connects to the simulator as PX4 does (retrying, saying that it waits), takes its clock from
HIL_SENSOR time and answers each sample with one HIL_ACTUATOR_CONTROLS. When the sensor data stops
(the simulator stalls for `SENSOR_SILENCE_S` of wall time, or disconnects) the ground links go on
on the wall clock: a HEARTBEAT with MAV_STATE_CRITICAL and a SYS_STATUS every second, a CRITICAL
STATUSTEXT saying why, commands answered (arming refused); it reconnects, and a simulator that comes
back on another clock (a restart) re-initialises the vehicle (`Vehicle.reinitialize`). `--sensors` is the same
protocol from a non-simulated source (hardware-in-the-loop rigs, sensor boards): then the
simulation-only options (`--state truth`, `--scenario`, which starts armed in the air) are refused.

MAVLink 2 signing (autopilot.mavlink.signing, as PX4): `--signing-key-file` is where the vehicle keeps
its key (PX4: the SD card); a key there, or one set later with SETUP_SIGNING, signs every ground link
and refuses unsigned commands. `--unsigned-link` lets one link accept unsigned frames (MAVSDK cannot
sign); it is refused unless that link is bound to a loopback address (`--bind api=127.0.0.1`) or
`--force-unsigned-link` is given, and warned about at start.

`--role fc` runs it as a flight controller only (PX4 on a vehicle whose companion computer runs
the arm, `amv-companion`): no joints, no end-effector services, common.xml streams only.
`--ground-links` picks PX4 SITL's UDP links: `api` 14580+I -> 14540+I (MAVSDK, offboard), `gcs`
18570+I -> 14550 (QGroundControl), `onboard` 14280+I -> 14030+I (PX4's link for onboard
computers; a companion's router serves the ground links instead).
"""

from __future__ import annotations

import math
import select
import signal
import socket
import sys
import time
import traceback
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from autopilot.core import STATE_SOURCES, FlightCore
from autopilot.vehicle import ROLES, Vehicle
from autopilot.mavlink.endpoint import EndpointError, open_endpoint, parse_uri
from autopilot.mavlink.ground import datagrams
from autopilot.mavlink.signing import KeyStore, KeyStoreError, SigningPolicy, readable_by_others
from autopilot.mavlink.sim_link import SimLink
from autopilot.params import PRESETS, ParamError, ParamStore
from autopilot.recording import AUTOPILOT_COLUMNS, autopilot_row
from autopilot.scenario import ScenarioError, load_autopilot_scenario
from autopilot.ulog import FlightLogger
from clitools import fail, parse_param_sets, pin_to_cpu, run_app, usable_cpus
from mavlink_dialect.lockstep import WAIT_POLICIES, WaitPolicy, resolve_wait_policy

SIM_BASE_PORT = 4560
GROUND_RX_SHARE = 0.02  # of the wall clock, per ground link (RxBudget; bench/bench_flood.py)
GROUND_RX_BURST_S = 0.01
SENSOR_SILENCE_S = 0.3  # wall time without a sensor sample before the data counts as lost
SILENT_HEARTBEAT_S = 1.0  # PX4's heartbeat interval, kept on the wall clock while the data is lost
AIDS = {"mocap": 0, "gps": 1}

app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)


def log(msg: str) -> None:
    print(f"autopilot: {msg}", flush=True)


class LoopTimer:
    """Wall-clock period of every scheduler loop (measured here, in the process shell: the core
    itself runs on sensor time and reads no clock). An overrun is a period longer than 1.5 times
    the nominal one: that loop missed a cycle."""

    def __init__(self, core: FlightCore, path: Path | None):
        self.path = path
        self.loops = core.scheduler.loops
        self._runs = [0] * len(self.loops)
        self._last = [None] * len(self.loops)
        self.periods: list[list[float]] = [[] for _ in self.loops]

    def after_step(self) -> None:
        if self.path is None:
            return
        now = time.perf_counter()
        for i, lp in enumerate(self.loops):
            if lp.runs != self._runs[i]:
                self._runs[i] = lp.runs
                last = self._last[i]
                if last is not None:
                    self.periods[i].append(now - last)
                self._last[i] = now

    def report(self) -> dict:
        out = {}
        for lp, per in zip(self.loops, self.periods):
            if not per:
                continue
            a = np.array(per)
            nominal = lp.period_us * 1e-6
            out[lp.name] = {
                "rate_hz": lp.rate_hz, "samples": int(a.size),
                "period_p50_ms": float(np.percentile(a, 50) * 1e3), "period_p99_ms": float(np.percentile(a, 99) * 1e3),
                "period_max_ms": float(a.max() * 1e3), "nominal_ms": nominal * 1e3,
                "overruns": int(np.sum(a > 1.5 * nominal)),
            }
        return out

    def write(self) -> None:
        if self.path is not None:
            import json

            self.path.write_text(json.dumps(self.report(), indent=2) + "\n")


class RxBudget:
    """How much wall time one ground link may spend reading and handling what arrives: a token
    bucket refilled at `GROUND_RX_SHARE` of the wall clock, at most `GROUND_RX_BURST_S` saved up.
    Ground stations send tens to hundreds of frames a second, which never reach it; a flood does,
    and then what it sent beyond the budget waits in the socket until the kernel drops it, instead
    of taking the CPU the flight (and in lockstep the simulator) needs. 2 % of a core is about
    2 000 frames a second per link of a flood's mix (about 10 us a frame with its reply), ten times
    what a busy ground station sends; in lockstep every share spent is lockstep speed lost
    (bench/bench_flood.py: the flooded vehicle's CPU per simulated second grows with the share,
    the flood costs nothing beyond it). `--ground-rx-share` raises it where every frame must be
    handled (bench/bench_fuzz.py). A process-shell policy: the sans-IO links handle whatever they
    are given.

    Reading is charged in this thread's CPU time (`charge`), not the wall clock: on a loaded
    machine the process is preempted in the middle of a frame for whole scheduler slices (4-10 ms),
    and one such slice charged as reading emptied the 10 ms bucket, leaving the link deaf for half a
    wall second: ten seconds of vehicle time in lockstep, enough to time a mission upload out."""

    def __init__(self, share: float | None = None, burst_s: float | None = None):
        self.share = GROUND_RX_SHARE if share is None else share
        self.burst_s = GROUND_RX_BURST_S if burst_s is None else burst_s
        self.tokens_s = self.burst_s
        self._last = time.perf_counter()
        self.throttled = 0  # times the budget ran out (frames may have been waiting)

    def refill(self) -> None:
        now = time.perf_counter()
        self.tokens_s = min(self.burst_s, self.tokens_s + (now - self._last) * self.share)
        self._last = now

    def left(self) -> bool:
        if self.tokens_s > 0.0:
            return True
        self.throttled += 1
        return False

    def spend(self, seconds: float) -> None:
        self.tokens_s -= seconds

    def charge(self, handle, *args):
        """Run `handle(*args)` and spend the CPU time it took (not the time it was preempted)."""
        t0 = time.thread_time()
        try:
            return handle(*args)
        finally:
            self.spend(time.thread_time() - t0)


class Recorder:
    """Rows of `autopilot.recording` at the logged samples (sample time multiple of the period)."""

    def __init__(self, path: Path | None, core: FlightCore, log_hz: float = 100.0):
        self.path, self.core = path, core
        self.period_us = int(round(1e6 / log_hz))
        self.rows: list[list[float]] = []

    def __call__(self, t_us: int, out) -> None:
        if self.path is not None and t_us % self.period_us == 0:
            self.rows.append(autopilot_row(t_us, self.core.bus, out))

    def write(self) -> None:
        if self.path is not None:
            with open(self.path, "wb") as f:
                np.save(f, np.array(self.rows, dtype=float).reshape(-1, len(AUTOPILOT_COLUMNS)))


@app.command()
def main_command(
    sim: Annotated[str | None, typer.Option("--sim", help="Simulator link URI (default tcp:127.0.0.1:4560+I).")] = None,
    sensors: Annotated[str | None, typer.Option("--sensors", help="Non-simulated sensor link URI (HIL rig).")] = None,
    instance: Annotated[int, typer.Option(help="Vehicle instance: ports and MAV_SYS_ID = I + 1.")] = 0,
    gains: Annotated[str, typer.Option(help="Gain preset: paper | tuned.")] = "tuned",
    state: Annotated[str, typer.Option(help="State source: estimated | truth (simulation only).")] = "estimated",
    aid: Annotated[str, typer.Option(help="Estimator aiding: mocap | gps.")] = "mocap",
    set_: Annotated[list[str], typer.Option("--set", help="Override a parameter: NAME=VALUE.")] = [],  # noqa: B006
    scenario: Annotated[Path | None, typer.Option(help="Start in a scenario's state (simulation only).")] = None,
    duration: Annotated[float | None, typer.Option(help="Stop after S seconds of sensor time.")] = None,
    record: Annotated[Path | None, typer.Option(help="Write the flight record (.npy) here at exit.")] = None,
    timing: Annotated[Path | None, typer.Option(help="Write wall-clock loop periods (JSON) here at exit.")] = None,
    lockstep_wait: Annotated[str, typer.Option(help="Sim link: how to wait for each sample: auto | adaptive | "
                                                    "spin | block (mavlink_dialect/lockstep.py).")] = "auto",
    cpu: Annotated[int | None, typer.Option(help="Run on this CPU only (with the plant on the same CPU, lockstep "
                                                 "needs one CPU: mavlink_dialect/lockstep.py).")] = None,
    spin_us: Annotated[float, typer.Option(help="Sim link: the longest spin for a sample before sleeping (wake-up "
                                                "latency vs CPU; 2500 keeps real-time jitter lowest).")] = 200.0,
    ground: Annotated[bool, typer.Option("--ground/--no-ground", help="Serve the ground links (UDP, as PX4).")] = True,
    params_file: Annotated[Path | None, typer.Option(help="Load parameters from and save them to this file.")] = None,
    speed_factor: Annotated[float, typer.Option(help="The simulator's speed factor (scales loss timeouts).")] = 1.0,
    remote_host: Annotated[str, typer.Option(help="Host the ground links send to.")] = "127.0.0.1",
    ulog_dir: Annotated[Path | None, typer.Option(help="Write a ULog per flight (arming to disarming) here.")] = None,
    signing_key_file: Annotated[Path | None, typer.Option(help="The vehicle's MAVLink signing key file (PX4: "
                                                          "/mavlink/mavlink-signing-key.bin on the SD card); "
                                                          "without it a key set by SETUP_SIGNING is kept in "
                                                          "memory only.")] = None,
    unsigned_link: Annotated[str | None, typer.Option(help="With a key, still accept unsigned frames on this "
                                                      "ground link (api | gcs): MAVSDK cannot sign.")] = None,
    force_unsigned_link: Annotated[bool, typer.Option(help="Allow --unsigned-link on a link bound to a "
                                                      "non-loopback address.")] = False,
    role: Annotated[str, typer.Option(help="onboard (the whole stack) | fc (flight controller only: the arm "
                                           "and the end-effector services are a companion's).")] = "onboard",
    ground_links: Annotated[str, typer.Option(help="UDP links to serve: api, gcs, onboard (comma-separated).")]
    = "api,gcs",
    ground_rx_share: Annotated[float, typer.Option(help="Share of the wall clock each ground link may spend "
                                                        "reading what arrives (0..1); a flood beyond it is left "
                                                        "to the kernel, which drops it.")] = GROUND_RX_SHARE,
    bind: Annotated[list[str], typer.Option("--bind", help="Address the ground links listen on (default "
                                            "0.0.0.0, as PX4 SITL): HOST for all, or LINK=HOST.")] = [],  # noqa: B006
) -> None:
    """The onboard autopilot process."""
    if sim is not None and sensors is not None:
        fail("give either --sim or --sensors, not both")
    if not (0 <= instance <= 9):
        fail(f"--instance must be 0..9, got {instance}")
    uri_text = sensors if sensors is not None else (sim or f"tcp:127.0.0.1:{SIM_BASE_PORT + instance}")
    is_sim = sensors is None
    try:
        uri = parse_uri(uri_text)
    except EndpointError as e:
        fail(str(e))
    overrides = parse_param_sets(set_)
    targets = ()
    if scenario is not None:
        if not is_sim:
            fail("--scenario starts the vehicle armed in the air: simulation only, refused on a --sensors link")
        try:
            sc = load_autopilot_scenario(scenario)
        except ScenarioError as e:
            fail(str(e))
        gains, state, targets = sc.gains, sc.state, sc.targets
        if role == "fc":
            targets = ()  # the end-effector timeline is the companion's to fly
        overrides = {**sc.params, **overrides}
        if duration is None:
            duration = sc.duration_s
    if gains not in PRESETS:
        fail(f"unknown gain preset {gains!r} (choose from {', '.join(PRESETS)})")
    if state not in STATE_SOURCES:
        fail(f"unknown state source {state!r} (choose from {', '.join(STATE_SOURCES)})")
    if state == "truth" and not is_sim:
        fail("--state truth needs a simulator's ground truth: refused on a --sensors link")
    if aid not in AIDS:
        fail(f"unknown aiding source {aid!r} (choose from {', '.join(AIDS)})")
    if role not in ROLES:
        fail(f"unknown role {role!r} (choose from {', '.join(ROLES)})")
    link_names = [n.strip() for n in ground_links.split(",") if n.strip()]
    bad = [n for n in link_names if n not in GROUND_PORTS]
    if bad:
        fail(f"unknown ground link {bad[0]!r} (choose from {', '.join(GROUND_PORTS)})")
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        fail(f"--duration must be a positive number of seconds, got {duration}")
    overrides.setdefault("EST_AID", AIDS[aid])
    overrides["MAV_SYS_ID"] = instance + 1  # PX4 SITL: MAV_SYS_ID = instance + 1
    try:
        params = ParamStore(gains, overrides)
    except ParamError as e:
        fail(str(e))
    if not (math.isfinite(spin_us) and 0 <= spin_us <= 100_000):
        fail(f"--spin-us must be within 0..100000, got {spin_us}")
    if lockstep_wait not in WAIT_POLICIES:
        fail(f"unknown --lockstep-wait {lockstep_wait!r} (choose from {', '.join(WAIT_POLICIES)})")
    pin_to_cpu(cpu)
    lockstep_wait = resolve_wait_policy(lockstep_wait, len(usable_cpus()))
    if not (math.isfinite(speed_factor) and speed_factor >= 0):
        fail(f"--speed-factor must be >= 0, got {speed_factor}")
    if not (math.isfinite(ground_rx_share) and 0 < ground_rx_share <= 1):
        fail(f"--ground-rx-share must be within 0..1 (and above 0), got {ground_rx_share}")
    binds = parse_binds(bind)
    check_unsigned_link(unsigned_link, binds, force_unsigned_link)
    signing = open_signing(signing_key_file, unsigned_link)
    sys.exit(fly(uri, params, state, targets, scenario is not None, duration, record, instance, timing, spin_us,
                 ground, params_file, speed_factor, remote_host, ulog_dir, signing, binds, role, tuple(link_names),
                 simulated=is_sim, lockstep_wait=lockstep_wait, ground_rx_share=ground_rx_share))


# (local base, remote base, remote follows the instance, profile) as PX4 SITL's rcS
GROUND_PORTS = {"api": (14580, 14540, True, "onboard"), "gcs": (18570, 14550, False, "normal"),
                "onboard": (14280, 14030, True, "onboard")}
DEFAULT_BIND = "0.0.0.0"  # PX4 SITL's


def parse_binds(items: list[str]) -> dict[str, str]:
    """`--bind HOST` (every ground link) and `--bind LINK=HOST` as {link: host}."""
    binds = dict.fromkeys(GROUND_PORTS, DEFAULT_BIND)
    for item in items:
        name, sep, host = item.rpartition("=")
        if not sep:
            binds = dict.fromkeys(GROUND_PORTS, item)
            continue
        if name not in GROUND_PORTS:
            fail(f"--bind {item!r}: unknown ground link {name!r} (choose from {', '.join(GROUND_PORTS)})")
        if not host:
            fail(f"--bind {item!r}: no address")
        binds[name] = host
    for name, host in binds.items():
        try:
            socket.getaddrinfo(host, None, socket.AF_INET, socket.SOCK_DGRAM)
        except socket.gaierror:
            fail(f"--bind: cannot resolve {host!r} for the {name} link")
    return binds


def is_loopback(host: str) -> bool:
    try:
        return all(info[4][0].startswith("127.") for info in socket.getaddrinfo(host, None, socket.AF_INET))
    except socket.gaierror:
        return False


def check_unsigned_link(name: str | None, binds: dict[str, str], force: bool) -> None:
    if name is None:
        if force:
            fail("--force-unsigned-link needs --unsigned-link")
        return
    if name not in GROUND_PORTS:
        fail(f"--unsigned-link {name!r}: unknown ground link (choose from {', '.join(GROUND_PORTS)})")
    if not is_loopback(binds[name]) and not force:
        fail(f"--unsigned-link {name}: that link listens on {binds[name]}, reachable from other hosts, so anyone "
             f"there could command the vehicle unsigned; bind it to this host (--bind {name}=127.0.0.1) or "
             "give --force-unsigned-link")


def open_signing(path: Path | None, unsigned_link: str | None) -> SigningPolicy:
    store = None
    if path is not None:
        if path.is_dir():
            fail(f"--signing-key-file {path}: is a directory")
        store = KeyStore(path)
    try:
        policy = SigningPolicy(store, unsigned_link)
    except KeyStoreError as e:
        fail(str(e))
    if store is not None and policy.active and readable_by_others(path):
        log(f"warning: the signing key file {path} is readable by other users: chmod 600 it")
    return policy


def open_ground_socket(local_port: int, host: str = DEFAULT_BIND) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((host, local_port))
    except OSError as e:
        s.close()
        if e.errno == 98:
            fail(f"UDP port {local_port} is busy ({e.strerror}): another autopilot instance running? Use --instance")
        fail(f"cannot listen on {host}:{local_port}: {e.strerror or e}")
    s.setblocking(False)
    return s


def fly(uri, params: ParamStore, state: str, targets, start_in_air: bool, duration_s: float | None,
        record: Path | None, instance: int, timing: Path | None = None, spin_us: float = 200.0,
        ground: bool = True, params_file: Path | None = None, speed_factor: float = 1.0,
        remote_host: str = "127.0.0.1", ulog_dir: Path | None = None, signing: SigningPolicy | None = None,
        binds: dict[str, str] | None = None, role: str = "onboard",
        link_names: tuple[str, ...] = ("api", "gcs"), simulated: bool = True, lockstep_wait: str = "adaptive",
        ground_rx_share: float = GROUND_RX_SHARE) -> int:
    signing = signing if signing is not None else SigningPolicy()
    binds = binds or dict.fromkeys(GROUND_PORTS, DEFAULT_BIND)
    signing.set_unix_time(time.time())
    vehicle = Vehicle(params, state, system_id=instance + 1, params_file=params_file, signing=signing, role=role,
                      log_dir=ulog_dir)
    for w in vehicle.load_warnings:
        log(f"parameters: {w}")
    vehicle.scale_failsafe_timeouts(speed_factor)
    core = vehicle.core
    core.incidents.on_contained = lambda where, e: log(f"contained an exception in {where} (the message was "
                                                       f"dropped):\n{traceback.format_exc()}")
    if start_in_air:
        vehicle.commander.arm_in_air()
    recorder = Recorder(record, core)
    timer = LoopTimer(core, timing)
    link_box: list = []  # the current sim link, for the log's view of the plant and outputs
    flight_log = FlightLogger(ulog_dir, core, params, lambda: vehicle.commander.nav, vehicle=vehicle,
                              simulator=lambda: link_box[0].simulator() if link_box else "SITL_UNKNOWN",
                              controls=lambda: link_box[0].last_controls if link_box else None)
    # Every STATUSTEXT sent (signing's included) becomes a logged message once, at the time it is sent.
    vehicle.ground.on_statustext = flight_log.message
    links = []
    if ground:
        told = []
        for name in link_names:
            local, remote, per_instance, profile = GROUND_PORTS[name]
            remote_port = remote + instance if per_instance else remote
            sock = open_ground_socket(local + instance, binds[name])
            links.append((vehicle.ground.add_link(name, profile), sock, (remote_host, remote_port)))
            told.append(f"{name} udp {local + instance} -> {remote_port}")
        log(f"ground links: {', '.join(told)}, MAV_SYS_ID {instance + 1}"
            + (", flight-controller role" if role == "fc" else ""))
        log_signing(signing, binds)

    def on_step(t_us: int, out) -> None:
        timer.after_step()
        recorder(t_us, out)
        flight_log.after_step(t_us, out)

    stop = {"flag": False}

    def on_signal(signum, frame):
        stop["flag"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    pending = list(targets)
    first_us: list[int] = []

    def before_step(t_us: int) -> None:
        if not first_us:
            first_us.append(t_us)
        while pending and (t_us - first_us[0]) >= pending[0].time_s * 1e6:
            core.set_ee_target(pending.pop(0).target)
        vehicle.before_step(t_us)

    next_ground_us = [0]

    budgets = {id(lk): RxBudget(ground_rx_share) for lk, _, _ in links}

    ground_socks = [sock for _, sock, _ in links]

    def service_ground(now_us: int, silent: bool = False, heartbeat: bool = True) -> None:
        # One select over every ground socket, then recv only where a datagram waits: an empty
        # socket's recv costs a raised BlockingIOError (and the budget's two CPU-clock reads),
        # which per link and poll was most of this function in lockstep.
        try:
            readable = select.select(ground_socks, (), (), 0)[0] if ground_socks else ()
        except (OSError, ValueError):  # a closed socket: try them all, as before
            readable = ground_socks
        for link, sock, remote in links:
            budget = budgets[id(link)]
            budget.refill()
            ready = sock in readable
            while budget.left():
                if not ready:
                    break
                try:
                    data = budget.charge(sock.recv, 65536)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break
                budget.charge(vehicle.ground.receive, link, data, now_us)
        signing.set_unix_time(time.time())
        for link, data in vehicle.ground.poll(now_us, silent, heartbeat).items():
            for lk, sock, remote in links:
                if lk is link:
                    for dgram in datagrams(data):
                        try:
                            sock.sendto(dgram, remote)
                        except OSError:
                            pass  # nobody listening on the remote port: UDP drops it, as PX4's does
        if silent:
            return
        # Every 10 ms, or at the shortest stream interval (a 200 Hz HIGHRES_IMU), keeping the phase.
        period = vehicle.ground.poll_interval_us()
        nxt = next_ground_us[0] + period
        next_ground_us[0] = nxt if nxt > now_us else now_us + period

    link = None
    source = "simulator" if simulated else "sensor link"
    watch = {"sample_wall": 0.0, "heartbeat_wall": 0.0, "time_us": None}

    def no_data(why: str | None = None) -> None:
        """No sensor sample now: after SENSOR_SILENCE_S (or at once with `why`) the data is lost and
        the ground links run on the wall clock; before that they are serviced as usual."""
        t = link.time_us if link is not None else None
        if t is None:
            return  # never had data: nothing to report yet (PX4 waits for its simulator too)
        wall = time.monotonic()
        if core.link_lost is None and (why is not None or wall - watch["sample_wall"] > SENSOR_SILENCE_S):
            vehicle.sensor_link_lost(t, why or f"no data from the {source} for {wall - watch['sample_wall']:.1f} s")
            watch["heartbeat_wall"] = 0.0
        if not links:
            return
        if core.link_lost is None:
            service_ground(t)
            return
        beat = wall >= watch["heartbeat_wall"]  # requests are answered at every call, the heartbeat once a second
        if beat:
            watch["heartbeat_wall"] = wall + SILENT_HEARTBEAT_S
        service_ground(t, silent=True, heartbeat=beat)

    try:
        while not stop["flag"]:
            ep = open_endpoint(uri, on_wait=log, should_stop=lambda: stop["flag"], on_idle=no_data)
            if ep is None:
                break
            log(f"simulator connected on {uri}")
            if hasattr(ep, "wait"):
                ep.wait = WaitPolicy(lockstep_wait, spin_us * 1e-6)
            link = SimLink(core, system_id=instance + 1, component_id=1, on_step=on_step, before_step=before_step,
                           on_gps=vehicle.on_gps, joints=vehicle.ee_services, failures=vehicle.failures,
                           simulated=simulated, defer_on_step=True,
                           last_time_us=link.time_us if link is not None else None,
                           on_discontinuity=vehicle.reinitialize)
            link_box[:] = [link]
            ep.send(link.connected())
            done = False
            while not stop["flag"]:
                data = ep.recv(0.1)
                if data is None:
                    no_data()
                    continue
                if data == b"":
                    break
                before = link.time_us
                out = link.receive(data)
                if out:
                    try:
                        ep.send(out)
                    except OSError:
                        break
                link.run_deferred()  # record after the reply is on its way: off the lockstep critical path
                now = link.time_us
                if now is not None and now != before:
                    watch["sample_wall"] = time.monotonic()
                    if core.link_lost is not None:
                        vehicle.sensor_link_regained(now)
                elif now is not None and time.monotonic() - watch["sample_wall"] > SENSOR_SILENCE_S:
                    no_data()  # bytes, but no sensor sample (junk, or only other messages)
                if links and now is not None and now >= next_ground_us[0]:
                    service_ground(now)
                if duration_s is not None and first_us and now is not None and \
                        now - first_us[0] >= int(round(duration_s * 1e6)):
                    done = True
                    break
            ep.close()
            if done:
                log(f"{duration_s:g} s of flight done, stopping")
                break
            if stop["flag"]:
                break
            if duration_s is not None:
                log("simulator disconnected before the end of the run")
                return 1
            log("simulator disconnected; reconnecting")
            no_data(f"the {source} disconnected")
            time.sleep(0.2)
    finally:
        if link is not None:
            link.run_deferred()
        try:
            signing.checkpoint()
        except KeyStoreError as e:
            log(f"signing: {e}")
        recorder.write()
        timer.write()
        flight_log.close()
        for f in flight_log.files:
            log(f"flight log {f}")
        for lk, sock, _ in links:
            sock.close()
            st = lk.codec.stats()
            log(f"ground link {lk.name}: {lk.received} messages, {st['bad_frames']} bad frames "
                f"({st['bad_bytes']} bytes) skipped, receive budget ran out {budgets[id(lk)].throttled} times")
        if link is not None:
            st = link.stats
            log(f"{st.sensor_samples} sensor samples, {st.actuator_replies} actuator replies, "
                f"{link.bad_frames} bad frames skipped")
    return 0


def log_signing(signing: SigningPolicy, binds: dict[str, str]) -> None:
    where = f" (key file {signing.store.path})" if signing.store is not None else ""
    if signing.active:
        log(f"MAVLink signing active on every ground link{where}: unsigned commands are refused")
    if signing.unsigned_link is not None:
        name = signing.unsigned_link
        log(f"warning: the {name} link accepts UNSIGNED frames even with a key (--unsigned-link; it listens on "
            f"{binds[name]}): anything that reaches it can command the vehicle")


def main(argv: list[str] | None = None) -> int:
    return run_app(app, "amv-autopilot", argv)


if __name__ == "__main__":
    sys.exit(main())
