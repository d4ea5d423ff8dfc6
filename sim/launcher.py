"""`amv-sitl`: start the plant and the autopilot as two processes, like `make px4_sitl`.

    amv-sitl [--instance I] [--speed-factor F | --lockstep-max] [--scenario FILE] [--viewer]
             [--seed N] [--gains G] [--state S] [--duration S --out DIR]
             [--signing KEYFILE [--unsigned-link api]] [--lockstep-wait W]
             [--companion [--fc-latency-ms MS] [--fc-jitter-ms MS] [--fc-loss P]]

`--companion` is the deployment with a companion computer, as three processes: the plant with the
arm's servos on an emulated Dynamixel bus, the autopilot as a flight controller only (`--role fc`,
PX4's onboard link 14280+I -> 14030+I and nothing else), and `amv-companion` (CLIK, the joint loop
on the servo bus, component 191), whose router serves the ground links (MAVSDK udp://:14540+I,
QGroundControl 14550). The flight-controller link can be impaired (`--fc-*`, or a scenario's
[fc_link] table); with `--out` the companion records it as OUT/fc_link.tlog.

Prints the MAVLink endpoints, forwards Ctrl-C / SIGTERM to both processes and stops them cleanly
(children also get SIGTERM if the launcher itself dies: no orphans). With `--duration S --out DIR`
both stop after S simulated seconds and the launcher writes the same metrics.json,
timeseries.csv and figures as `amv-sim`, from the two processes' records.

Signing (MAVLink 2, as PX4 SITL): by default the vehicle has no key, unless one was provisioned with
SETUP_SIGNING (`amv-gcs signing setup`) into its key file in the state folder
($XDG_STATE_HOME/amv/mavlink/mavlink-signing-key-I.bin, PX4's rootfs/mavlink/ file), where it
persists. `--signing KEYFILE` provisions both ends for this run only: the vehicle starts with that key
(KEYFILE is created, random and owner-only, if it does not exist) and the `--run` command gets
AMV_GCS_KEY_FILE=KEYFILE, so amv-gcs signs. MAVSDK cannot sign: `--unsigned-link api` lets the API
link (bound to 127.0.0.1 then) accept unsigned frames.
"""

from __future__ import annotations

import ctypes
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from clitools import check_cpu, fail, run_app
from mavlink_dialect.lockstep import WAIT_POLICIES

SIM_BASE_PORT = 4560
app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)


def _die_with_parent() -> None:
    """In the child: get SIGTERM when the launcher dies (Linux prctl PR_SET_PDEATHSIG)."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)
    except OSError:
        pass


def port_free(port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        s.bind(("0.0.0.0", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def udp_port_free(port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("0.0.0.0", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def wait_listening(port: int, proc: subprocess.Popen, timeout_s: float = 20.0) -> bool:
    """Wait until the plant listens (its port can no longer be bound), without connecting to it:
    a probe connection would count as a flight stack that came and went."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            return False
        if not port_free(port):
            return True
        time.sleep(0.05)
    return False


class Children:
    def __init__(self) -> None:
        self.procs: list[tuple[str, subprocess.Popen]] = []

    def start(self, name: str, argv: list[str]) -> subprocess.Popen:
        p = subprocess.Popen(argv, preexec_fn=_die_with_parent)
        self.procs.append((name, p))
        return p

    def stop(self, timeout_s: float = 5.0) -> None:
        for _, p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout_s
        for _, p in self.procs:
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@app.command()
def main_command(
    instance: Annotated[int, typer.Option(help="Vehicle instance (ports + I, MAV_SYS_ID I + 1).")] = 0,
    speed_factor: Annotated[float, typer.Option(help="Sim time per wall time (1 = real time).")] = 1.0,
    lockstep_max: Annotated[bool, typer.Option("--lockstep-max", help="As fast as the autopilot answers.")] = False,
    scenario: Annotated[str | None, typer.Option(help="Scenario TOML file or bundled name (paper).")] = None,
    viewer: Annotated[bool, typer.Option("--viewer", help="Open the MuJoCo viewer (needs a display).")] = False,
    seed: Annotated[int | None, typer.Option(help="Sensor-noise seed.")] = None,
    gains: Annotated[str | None, typer.Option(help="Gain preset (without a scenario).")] = None,
    state: Annotated[str | None, typer.Option(help="State source (without a scenario).")] = None,
    duration: Annotated[float | None, typer.Option(help="Stop after S simulated seconds.")] = None,
    out: Annotated[Path | None, typer.Option(help="With --duration or --run: write metrics, time series, figures.")] = None,
    params_file: Annotated[Path | None, typer.Option(help="Autopilot parameter file (default: one per instance "
                                                   "under $XDG_STATE_HOME/amv).")] = None,
    ulog_dir: Annotated[Path | None, typer.Option(help="Onboard ULog per flight (default: OUT/ulog with --out, "
                                                "else $XDG_STATE_HOME/amv/logs).")] = None,
    run_cmd: Annotated[str | None, typer.Option("--run", help="Run this command against the stack (e.g. a mission "
                                                "script), then stop; exit with its code.")] = None,
    signing: Annotated[Path | None, typer.Option("--signing", metavar="KEYFILE",
                                                 help="Sign with this key (created if missing) on the vehicle "
                                                      "for this run, and give it to --run as "
                                                      "AMV_GCS_KEY_FILE.")] = None,
    unsigned_link: Annotated[str | None, typer.Option(help="With a key, the vehicle still accepts unsigned frames "
                                                      "on this link (api: MAVSDK cannot sign), bound to "
                                                      "127.0.0.1.")] = None,
    companion: Annotated[bool, typer.Option("--companion", help="Flight controller + amv-companion + servo bus "
                                                                "(the companion-computer deployment).")] = False,
    fc_latency_ms: Annotated[float | None, typer.Option(help="--companion: added FC-link latency (ms).")] = None,
    fc_jitter_ms: Annotated[float | None, typer.Option(help="--companion: added FC-link jitter (ms).")] = None,
    fc_loss: Annotated[float | None, typer.Option(help="--companion: FC-link datagram loss (0..1).")] = None,
    lockstep_wait: Annotated[str, typer.Option(help="How both processes wait for each other: auto | adaptive | "
                                                    "spin | block.")] = "auto",
    cpu: Annotated[int | None, typer.Option(help="Run plant and autopilot on this one CPU (lockstep is serial: "
                                                 "one CPU serves both, the others stay free).")] = None,
) -> None:
    """Run plant and autopilot as two processes on the PX4 simulator MAVLink API."""
    from sim.cli import prepare_out_dir
    from sim.scenario import ScenarioError, load_scenario

    if not (0 <= instance <= 9):
        fail(f"--instance must be 0..9, got {instance}")
    if lockstep_wait not in WAIT_POLICIES:
        fail(f"unknown --lockstep-wait {lockstep_wait!r} (choose from {', '.join(WAIT_POLICIES)})")
    check_cpu(cpu)  # before anything starts; the plant and the autopilot pin themselves
    if not lockstep_max and not (math.isfinite(speed_factor) and speed_factor > 0):
        fail(f"--speed-factor must be positive, got {speed_factor}")
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        fail(f"--duration must be a positive number of seconds, got {duration}")
    if out is not None and duration is None and run_cmd is None:
        fail("--out needs --duration or --run (the run must end to write its results)")
    if run_cmd is not None and duration is not None:
        fail("give --run or --duration, not both")
    run_argv = None
    if run_cmd is not None:
        import shlex

        run_argv = shlex.split(run_cmd)
        if not run_argv:
            fail("--run needs a command")
    if viewer and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        fail("--viewer needs a display (DISPLAY is not set); run without --viewer, or under xvfb-run")
    sc = None
    if scenario is not None:
        try:
            sc = load_scenario(scenario)
        except ScenarioError as e:
            fail(str(e))
        if duration is None and out is not None:
            duration = sc.autopilot.duration_s
    if unsigned_link is not None and unsigned_link not in ("api", "gcs"):
        fail(f"--unsigned-link {unsigned_link!r}: choose api or gcs")
    port = SIM_BASE_PORT + instance
    if not port_free(port):
        fail(f"TCP port {port} is busy: another simulator (instance {instance}) is running? "
             f"Stop it or use --instance")
    if companion and (signing is not None or unsigned_link is not None):
        fail("--signing and --unsigned-link are not available with --companion yet (the companion's links do "
             "not sign)")
    if not companion and any(v is not None for v in (fc_latency_ms, fc_jitter_ms, fc_loss)):
        fail("--fc-latency-ms, --fc-jitter-ms and --fc-loss need --companion")
    if companion:
        from companion.scenario import FcLink
        from companion.scenario import ScenarioError as LinkError

        try:
            FcLink().override(fc_latency_ms, fc_jitter_ms, fc_loss)
        except LinkError as e:
            fail(str(e))
        for p in (14030 + instance, 14280 + instance):
            if not udp_port_free(p):
                fail(f"UDP port {p} is busy: another companion or autopilot (instance {instance}) is running?")
    if out is not None:
        out = prepare_out_dir(out)
    py = sys.executable
    work = Path(tempfile.mkdtemp(prefix="amv-sitl-"))
    plant_rec, ap_rec = work / "plant.npy", work / "autopilot.npy"
    plant_argv = [py, "-m", "sitl.main", "--instance", str(instance)]
    plant_argv += ["--lockstep-max"] if lockstep_max else ["--speed-factor", str(speed_factor)]
    ap_argv = [py, "-m", "autopilot.main", "--instance", str(instance)]
    if sc is not None:
        plant_argv += ["--scenario", str(sc.path), "--wait-first-actuator"]
        ap_argv += ["--scenario", str(sc.path)]
    else:  # a PX4-style session: the real Pelican on the ground, tuned gains, parameters kept
        plant_argv += ["--preset", "realistic", "--keyframe", "ground"]
        if params_file is None:
            state_dir = state_folder()
            state_dir.mkdir(parents=True, exist_ok=True)
            params_file = state_dir / f"parameters-{instance}.params"
        ap_argv += ["--params-file", str(params_file)]
    ap_argv += signing_argv(instance, work, signing, unsigned_link)
    if ulog_dir is None:
        ulog_dir = out / "ulog" if out is not None else state_folder() / "logs"
    ap_argv += ["--ulog-dir", str(ulog_dir)]
    # Loss timeouts in sensor time, scaled as PX4's rcS does; lockstep-max has no fixed factor,
    # so it is given the highest it reaches here (about 30x).
    ap_argv += ["--speed-factor", "30" if lockstep_max else repr(speed_factor)]
    plant_argv += ["--lockstep-wait", lockstep_wait]
    ap_argv += ["--lockstep-wait", lockstep_wait]
    if cpu is not None:
        plant_argv += ["--cpu", str(cpu)]
        ap_argv += ["--cpu", str(cpu)]
    if seed is not None:
        plant_argv += ["--seed", str(seed)]
    if viewer:
        plant_argv.append("--viewer")
    if gains is not None:
        ap_argv += ["--gains", gains]
    if state is not None:
        ap_argv += ["--state", state]
    if duration is not None:
        plant_argv += ["--duration", repr(duration)]
        ap_argv += ["--duration", repr(duration)]
    if out is not None:
        plant_argv += ["--record", str(plant_rec)]
        ap_argv += ["--record", str(ap_rec)]
    comp_argv = None
    if companion:
        bus_path = work / "servo_bus"
        plant_argv += ["--servo-bus", str(bus_path)]
        ap_argv += ["--role", "fc", "--ground-links", "onboard"]
        comp_gains = gains or (sc.autopilot.gains if sc is not None else "tuned")
        # The bus paces the companion in lockstep; a held servo read may wait up to the plant's
        # lockstep timeout for the flight controller, so the servo timeout is longer than that.
        comp_argv = [py, "-m", "companion.main", "--instance", str(instance), "--servo-bus", str(bus_path),
                     "--clock", "bus", "--bus-timeout-ms", "1000", "--gains", comp_gains]
        if sc is not None:
            comp_argv += ["--scenario", str(sc.path)]
        for flag, v in (("--fc-latency-ms", fc_latency_ms), ("--fc-jitter-ms", fc_jitter_ms), ("--fc-loss", fc_loss)):
            if v is not None:
                comp_argv += [flag, repr(v)]
        if out is not None:
            comp_argv += ["--fc-tlog", str(out / "fc_link.tlog")]

    kids = Children()
    stopping = {"flag": False}

    def on_signal(signum, frame):
        stopping["flag"] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    t0 = time.perf_counter()
    rc = 0
    try:
        plant = kids.start("plant", plant_argv)
        if not wait_listening(port, plant):
            fail(f"the plant did not start listening on TCP port {port} (exit code {plant.poll()})")
        print(f"amv-sitl: instance {instance}: simulator (plant) on TCP {port}; autopilot MAV_SYS_ID {instance + 1}"
              + (" (flight controller) + amv-companion (component 191)" if companion else "")
              + f"; ground links: MAVSDK/API udp://:{14540 + instance}, GCS udp://:14550", flush=True)
        ap = kids.start("autopilot", ap_argv)
        if comp_argv is not None:
            kids.start("companion", comp_argv)
        if run_argv is not None:
            env = dict(os.environ, AMV_GCS_KEY_FILE=str(signing)) if signing is not None else None
            try:
                job = subprocess.Popen(run_argv, preexec_fn=_die_with_parent, env=env)
            except OSError as e:
                fail(f"cannot run {run_argv[0]!r}: {e.strerror or e}")
            while job.poll() is None and not stopping["flag"]:
                if any(p.poll() is not None for _, p in kids.procs):
                    print("amv-sitl: the stack stopped while the command ran", file=sys.stderr)
                    job.terminate()
                    break
                time.sleep(0.05)
            if job.poll() is None:
                job.terminate()
                job.wait(10)
            rc = job.returncode if job.returncode is not None else 1
            kids.stop()
            if out is not None:
                wr = write_results(plant_rec, ap_rec, out, time.perf_counter() - t0, sc)
                rc = rc or wr
            raise typer.Exit(rc)
        while not stopping["flag"]:
            if plant.poll() is not None and ap.poll() is not None:
                break
            if duration is None and any(p.poll() is not None for _, p in kids.procs):
                break  # one died in an open-ended run: stop the others
            time.sleep(0.05)
        codes = {name: p.poll() for name, p in kids.procs}
        if duration is not None and not stopping["flag"]:
            for name, p in kids.procs:
                try:
                    codes[name] = p.wait(30)
                except subprocess.TimeoutExpired:
                    codes[name] = None
        bad = {n: c for n, c in codes.items() if c not in (0, None)}
        if bad and not stopping["flag"]:
            print(f"amv-sitl: {', '.join(f'{n} exited with {c}' for n, c in bad.items())}", file=sys.stderr)
            rc = 1
    finally:
        kids.stop()
    wall = time.perf_counter() - t0
    if stopping["flag"]:
        print("amv-sitl: stopped", flush=True)
        raise typer.Exit(130 if rc == 0 else rc)
    if out is not None and rc == 0:
        rc = write_results(plant_rec, ap_rec, out, wall, sc)
    raise typer.Exit(rc)


def state_folder() -> Path:
    """Where the vehicles keep their state between runs (parameters, flight logs, signing keys)."""
    return Path(os.environ.get("XDG_STATE_HOME", Path.home() / ".local" / "state")) / "amv"


def vehicle_key_file(instance: int) -> Path:
    """The vehicle's own key file in the state folder (PX4 SITL: rootfs/mavlink/mavlink-signing-key.bin)."""
    return state_folder() / "mavlink" / f"mavlink-signing-key-{instance}.bin"


def signing_argv(instance: int, work: Path, key_file: Path | None, unsigned_link: str | None) -> list[str]:
    """The autopilot's signing options; with ``key_file`` the vehicle gets that key for this run only (a key
    file of its own in the run's folder), as if SETUP_SIGNING had provisioned it over a trusted link."""
    from autopilot.mavlink.signing import KeyStore, KeyStoreError
    from gcs.keys import KeyFileError, key_id, load_or_create
    from mavlink_dialect import signing_timestamp

    argv: list[str] = []
    if key_file is None:
        store = vehicle_key_file(instance)
        try:
            has_key = KeyStore(store).load()[0] is not None
        except KeyStoreError as e:
            fail(str(e))
        if has_key:
            print(f"amv-sitl: the vehicle has a signing key ({store}): unsigned peers such as MAVSDK are refused "
                  "(--unsigned-link api, or `amv-gcs signing remove`)", flush=True)
    else:
        try:
            key, created = load_or_create(key_file)
        except KeyFileError as e:
            fail(str(e))
        store = work / "mavlink-signing-key.bin"
        try:
            KeyStore(store).save(key, signing_timestamp(time.time()))
        except KeyStoreError as e:
            fail(str(e))
        print(f"amv-sitl: signing with key id {key_id(key)} ({'created ' if created else ''}{key_file}) on the "
              f"vehicle; ground: amv-gcs --key-file {key_file} ...", flush=True)
    argv += ["--signing-key-file", str(store)]
    if unsigned_link is not None:
        argv += ["--unsigned-link", unsigned_link, "--bind", f"{unsigned_link}=127.0.0.1"]
    return argv


def write_results(plant_rec: Path, ap_rec: Path, out: Path, wall_s: float, sc) -> int:
    from sim.cli import write_outputs
    from sim.record import merge
    from sim.runner import RunResult

    try:
        rec = merge(np.load(plant_rec), np.load(ap_rec))
    except (OSError, ValueError) as e:
        print(f"amv-sitl: error: the processes left no usable records ({e})", file=sys.stderr)
        return 1
    sat = rec["saturated"]
    late = rec["time_s"] >= 1.0
    sim_s = float(rec["time_s"][-1]) if len(rec["time_s"]) else 0.0
    result = RunResult(rec, sim_s, wall_s, float(np.mean(sat)) if len(sat) else 0.0,
                       float(np.mean(sat[late])) if late.any() else 0.0, len(sat))
    config = {"task": "scenario" if sc else "sitl", "scenario": sc.name if sc else None,
              "path_kind": "two processes, lockstep", "note": "saturation fractions from 100 Hz records"}
    m = write_outputs(result, out, config, f"scenario {sc.name} (two processes)" if sc else
                      "flight (two processes: amv-plant + amv-autopilot)")
    from sim.cli import _print_summary

    _print_summary(m, out)
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_app(app, "amv-sitl", argv)


if __name__ == "__main__":
    sys.exit(main())
