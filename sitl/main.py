"""`amv-plant`: the MuJoCo plant as a PX4 simulator (TCP 4560 + instance, or a serial port).

    amv-plant [--instance I] [--speed-factor F | --lockstep-max] [--scenario FILE] [--viewer]
              [--seed N] [--duration S] [--record FILE] [--wait-first-actuator]
              [--serial DEVICE[:BAUD]] [--servo-bus PATH] [--lockstep-wait adaptive|spin|block] [--spin-us N]
              [--on-reconnect resume|reset]

`--serial` serves the simulator API on a serial port instead of TCP (PX4 HITL: the flight
controller on USB or a UART, as `jmavsim -serial DEVICE BAUD`; default 921600 baud).
`--servo-bus PATH` puts the arm's two servos on an emulated Dynamixel Protocol 2.0 bus: a
pseudo-terminal whose slave device is linked at PATH, which a companion opens like a U2D2
(`sitl/dynamixel.py` has the servo model); the joints then leave the HIL stream.
`--on-reconnect` is what a flight stack connecting after another one finds (`sitl/server.py`):
`resume` the vehicle as it was, `reset` back to its start.
"""

from __future__ import annotations

import math
import os
import signal
import sys
from pathlib import Path
from typing import Annotated

import typer

from clitools import fail, pin_to_cpu, run_app, usable_cpus
from mavlink_dialect.lockstep import WAIT_POLICIES, resolve_wait_policy
from sitl.model.presets import PRESETS
from sitl.plant import KEYFRAMES, Plant
from sitl.scenario import PlantScenario, ScenarioError, load_plant_scenario
from sitl.sensors import SensorConfig
from sitl.faults import FaultTimeline
from sitl.server import RECONNECT_POLICIES, PlantServer, PortBusy, ServerConfig

app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)


def log(msg: str) -> None:
    print(msg, flush=True)


def home_from_env(cfg: SensorConfig) -> SensorConfig:
    """PX4_HOME_LAT/LON/ALT, as Gazebo and jMAVSim honour them."""
    from dataclasses import replace

    vals = {}
    for var, key in (("PX4_HOME_LAT", "home_lat_deg"), ("PX4_HOME_LON", "home_lon_deg"), ("PX4_HOME_ALT", "home_alt_m")):
        if var in os.environ:
            try:
                vals[key] = float(os.environ[var])
            except ValueError:
                fail(f"{var}={os.environ[var]!r} is not a number")
    return replace(cfg, **vals)


@app.command()
def main_command(
    instance: Annotated[int, typer.Option(help="Vehicle instance: TCP port 4560 + I.")] = 0,
    speed_factor: Annotated[float, typer.Option(help="Sim time per wall time (1 = real time).")] = 1.0,
    lockstep_max: Annotated[bool, typer.Option("--lockstep-max", help="Run as fast as the flight stack answers.")] = False,
    scenario: Annotated[Path | None, typer.Option(help="Scenario TOML: vehicle, sensors, disturbances.")] = None,
    preset: Annotated[str | None, typer.Option(help="Vehicle preset (without a scenario): paper | realistic.")] = None,
    keyframe: Annotated[str | None, typer.Option(help="Initial keyframe: hover | ground.")] = None,
    viewer: Annotated[bool, typer.Option("--viewer", help="MuJoCo window (headless if there is no display).")] = False,
    seed: Annotated[int | None, typer.Option(help="Sensor-noise seed.")] = None,
    duration: Annotated[float | None, typer.Option(help="Stop after S s of flight (from the first reply).")] = None,
    record: Annotated[Path | None, typer.Option(help="Write the plant's flight record (.npy) at exit.")] = None,
    wait_first_actuator: Annotated[bool, typer.Option("--wait-first-actuator",
                                                      help="Do not step before the first reply.")] = False,
    lockstep_timeout: Annotated[float, typer.Option(help="Wall seconds to wait for each reply.")] = 0.5,
    pace_spin_ms: Annotated[float, typer.Option(help="Real-time pacing: spin this long before a step (the rest "
                                                      "of the wait sleeps).")] = 0.3,
    serial: Annotated[str | None, typer.Option("--serial", help="Serve a serial port (HITL): DEVICE[:BAUD].")] = None,
    servo_bus: Annotated[Path | None, typer.Option(help="Put the arm's servos on a Dynamixel bus: a "
                                                        "pseudo-terminal linked at this path.")] = None,
    lockstep_wait: Annotated[str, typer.Option(help="Lockstep: how to wait for each reply: auto | adaptive | spin | "
                                                    "block (mavlink_dialect/lockstep.py).")] = "auto",
    cpu: Annotated[int | None, typer.Option(help="Run on this CPU only (with the autopilot on the same CPU, "
                                                 "lockstep needs one CPU: mavlink_dialect/lockstep.py).")] = None,
    spin_us: Annotated[float, typer.Option(help="Lockstep: the longest spin for a reply before sleeping.")] = 200.0,
    on_reconnect: Annotated[str, typer.Option(help="What a flight stack connecting after another one finds: "
                                              "resume (the vehicle as it was) | reset (back to the start).")] = "resume",
) -> None:
    """The MuJoCo plant behind the PX4 simulator MAVLink API."""
    if not (0 <= instance <= 9):
        fail(f"--instance must be 0..9, got {instance}")
    if lockstep_max:
        speed_factor = 0.0
    elif not (math.isfinite(speed_factor) and speed_factor > 0):
        fail(f"--speed-factor must be positive, got {speed_factor}")
    if not (math.isfinite(lockstep_timeout) and lockstep_timeout > 0):
        fail(f"--lockstep-timeout must be positive, got {lockstep_timeout}")
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        fail(f"--duration must be a positive number of seconds, got {duration}")
    sc = PlantScenario()
    if scenario is not None:
        try:
            sc = load_plant_scenario(scenario)
        except ScenarioError as e:
            fail(str(e))
    preset = preset or sc.preset
    keyframe = keyframe or sc.keyframe
    if preset not in PRESETS:
        fail(f"unknown vehicle preset {preset!r} (choose from {', '.join(PRESETS)})")
    if keyframe not in KEYFRAMES:
        fail(f"unknown keyframe {keyframe!r} (choose from {', '.join(KEYFRAMES)})")
    seed = sc.seed if seed is None else seed
    if seed < 0:
        fail(f"--seed must be >= 0, got {seed}")
    sensors = home_from_env(SensorConfig(gps_enabled=sc.gps, mocap_enabled=sc.mocap))
    if not sc.noise:
        sensors = sensors.without_noise()
    if on_reconnect not in RECONNECT_POLICIES:
        fail(f"unknown --on-reconnect {on_reconnect!r} (choose from {', '.join(RECONNECT_POLICIES)})")
    plant = Plant(preset, seed=seed, sensors=sensors)
    if sc.payload_kg:
        plant.set_payload_mass(sc.payload_kg)

    faults = FaultTimeline(sc.faults)

    def start_state() -> None:
        plant.reset(keyframe)
        plant.set_payload_mass(sc.payload_kg)  # (a dropped payload is back)
        if any(sc.wind_force_ned_n):
            plant.set_wind_force(sc.wind_force_ned_n)
        faults.restart()  # the timeline runs on the plant's clock, which starts again

    start_state()
    if not (math.isfinite(pace_spin_ms) and 0 <= pace_spin_ms <= 100):
        fail(f"--pace-spin-ms must be within 0..100, got {pace_spin_ms}")
    if not (math.isfinite(spin_us) and 0 <= spin_us <= 100_000):
        fail(f"--spin-us must be within 0..100000, got {spin_us}")
    if lockstep_wait not in WAIT_POLICIES:
        fail(f"unknown --lockstep-wait {lockstep_wait!r} (choose from {', '.join(WAIT_POLICIES)})")
    pin_to_cpu(cpu)
    lockstep_wait = resolve_wait_policy(lockstep_wait, len(usable_cpus()))
    device, baud = parse_serial(serial) if serial is not None else (None, 921600)
    cfg = ServerConfig(instance=instance, speed_factor=speed_factor, lockstep_timeout_s=lockstep_timeout,
                       pace_spin_s=pace_spin_ms * 1e-3, spin_s=spin_us * 1e-6, wait_policy=lockstep_wait,
                       wait_first_actuator=wait_first_actuator, duration_s=duration, record_path=record, viewer=viewer,
                       serial_device=device, serial_baud=baud, on_reconnect=on_reconnect)
    bus = None
    if servo_bus is not None:
        from sitl.dynamixel import ServoBus
        from sitl.servo_port import ServoBusPort

        if not servo_bus.parent.is_dir():
            fail(f"--servo-bus: folder {str(servo_bus.parent)!r} does not exist")
        if servo_bus.exists() and not servo_bus.is_symlink():
            fail(f"--servo-bus: {str(servo_bus)!r} exists and is not a link this program made")
        try:
            bus = ServoBusPort(ServoBus(step_us=plant.step_us), servo_bus)
        except OSError as e:
            fail(f"--servo-bus: cannot create {str(servo_bus)!r}: {e.strerror or e}")
    server = PlantServer(plant, cfg, log=log, servo_bus=bus, reset=start_state, faults=faults)
    try:
        server.bind()
    except PortBusy as e:
        fail(e.strerror)
    except OSError as e:
        where = f"serial port {device}" if device else f"TCP port {cfg.port}"
        fail(f"cannot open {where}: {e.strerror or e}")
    if viewer and not server.open_viewer():
        log("simulator: no display found; running headless")
    signal.signal(signal.SIGTERM, lambda *a: server.stop())
    signal.signal(signal.SIGINT, lambda *a: server.stop())
    pace = "lockstep-max" if speed_factor == 0 else f"speed factor {speed_factor:g}"
    log(f"simulator: {preset} vehicle at {keyframe}, seed {seed}, {pace}")
    if bus is not None:
        bus.start()
        log(f"simulator: arm servos (Dynamixel Protocol 2.0, XM430-W350 ids 1, 2, 1 Mbps) on {bus.path}")
    try:
        server.serve()
    finally:
        if bus is not None:
            st = bus.bus.stats
            log(f"simulator: servo bus: {st.instructions} instructions, {st.goal_writes} goal writes, "
                f"{st.crc_errors} CRC errors, {st.overruns} overruns, {st.misses} lockstep misses, "
                f"longest cycle {st.wire_us_max:.0f} us on the wire")
            bus.close()
    log(server.summary())


def parse_serial(text: str) -> tuple[str, int]:
    """DEVICE[:BAUD] (jMAVSim's default HITL rate 921600)."""
    device, sep, baud = text.rpartition(":")
    if not sep or not baud.isdigit():
        device, baud = text, "921600"
    if not device:
        fail(f"--serial expects DEVICE[:BAUD], got {text!r}")
    return device, int(baud)


def main(argv: list[str] | None = None) -> int:
    return run_app(app, "amv-plant", argv)


if __name__ == "__main__":
    sys.exit(main())
