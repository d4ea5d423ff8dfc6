"""The plant behind TCP or a serial port: the simulator end of the PX4 simulator MAVLink API.

The plant listens on TCP 4560 + instance (SITL), or serves a serial port (`serial_device`: HITL,
a flight controller on USB or a UART, as jMAVSim's `-serial DEVICE BAUD` does), and serves one
flight stack at a time. Per sensor step: send the readings, wait for the HIL_ACTUATOR_CONTROLS
that answers them, apply, integrate.

- Transports: `TcpTransport` accepts one client at a time; `SerialTransport` opens the device
  (raw 8N1 at the baud rate) and treats the line as connected while it can be read; a device that
  goes away (a flight controller rebooting on USB: EIO) is a disconnect, and the device path is
  opened again when it is back.
- With a servo bus (`servo_bus`, `sitl.servo_port.ServoBusPort`) the arm's servos are served on it
  instead of HIL_ACTUATOR_CONTROLS channels 4-5 (those are then ignored, and ARM_JOINT_STATE is
  not sent: the joint encoders are the servos'); each step also waits for the bus master's goal
  (the bus's own lockstep, with the same timeout).

- Before the first actuator message the plant freewheels (PX4 boots on the sensor stream before it
  answers): it waits for no reply and holds its initial commands (the trim, at the `hover`
  keyframe). With `wait_first_actuator` it instead waits for the first reply before it steps at
  all, so an autopilot started with the plant begins at plant time 0 (reproducible runs).
- After that every step waits for the reply, up to `lockstep_timeout_s` of wall time; a miss is
  counted and the step proceeds with the last commands, so a stalled client never deadlocks it.
- Pacing: `speed_factor` 1.0 keeps sim time on the wall clock, F > 1 runs F times faster, 0 runs
  as fast as the flight stack answers (lockstep-max).
- When the client disconnects the plant stops stepping and waits for a new one. What the next one
  finds is `on_reconnect`: "resume" (the default) keeps the vehicle's state and clock, so a flight
  stack that reconnects (or one started in the air) takes the flight over where it stopped; "reset"
  puts the vehicle back to its start (`reset`: the keyframe and the scenario's disturbances) with
  its clock at 0, which a reconnecting autopilot sees as a restarted simulator (it re-initialises).
  Either way the plant does not freewheel after a reconnection: it sends the first sample and waits
  for the new stack's first reply before it steps again, so no physics runs on the old stack's last
  commands.
"""

from __future__ import annotations

import errno
import os
import selectors
import socket
import termios
import time
import tty
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import select

import numpy as np

from mavlink_dialect.lockstep import WaitPolicy
from sitl.faults import FaultTimeline
from sitl.hil import HIL_TIME_ORIGIN_US, PlantLink
from sitl.plant import Plant
from sitl.recording import PLANT_COLUMNS, plant_row

BASE_PORT = 4560


class PortBusy(OSError):
    pass


@dataclass
class ServerConfig:
    instance: int = 0
    host: str = "0.0.0.0"
    speed_factor: float = 1.0  # 0 = as fast as the client answers
    lockstep_timeout_s: float = 0.5
    wait_policy: str = "adaptive"  # lockstep: how to wait for the reply (mavlink_dialect/lockstep.py)
    spin_s: float = 200e-6  # the longest spin for a reply before sleeping in select
    # Real-time pacing: spin (not sleep) this long before each step. 0.3 ms covers the median
    # oversleep of a short sleep here (about 90 us, p90 160 us); at 1.5 ms the plant spun three
    # quarters of every 2 ms step: 81 % of a CPU against 23 % (tuned_estimated at --speed-factor 1
    # on a 2-core machine), for the same autopilot loop timing (attitude period p99 4.47 / 4.47 ms
    # against 4.49 / 4.49 ms in alternating runs; pure sleep let one period reach 40 ms).
    pace_spin_s: float = 0.0003
    wait_first_actuator: bool = False
    duration_s: float | None = None  # stop after this much flight time (from the first reply)
    record_path: Path | None = None
    log_hz: float = 100.0
    viewer: bool = False
    serial_device: str | None = None  # HITL: serve this serial port instead of TCP
    serial_baud: int = 921600
    on_reconnect: str = "resume"  # or "reset": see the module docstring

    @property
    def port(self) -> int:
        return BASE_PORT + self.instance


class TcpTransport:
    """TCP 4560 + instance: one flight stack connects (PX4 SITL's simulator link)."""

    def __init__(self, cfg: ServerConfig):
        self.cfg = cfg
        self.sock: socket.socket | None = None

    def describe(self) -> str:
        return f"TCP port {self.cfg.port}"

    def bind(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((self.cfg.host, self.cfg.port))
        except OSError as e:
            s.close()
            if e.errno == errno.EADDRINUSE:
                raise PortBusy(e.errno, f"TCP port {self.cfg.port} is busy: another simulator (instance "
                                        f"{self.cfg.instance}) is running? Use --instance to pick another") from None
            raise
        s.listen(1)
        s.setblocking(False)
        self.sock = s

    def accept(self, timeout_s: float):
        """(connection, who) or None."""
        r, _, _ = select.select([self.sock], [], [], timeout_s)
        if not r:
            return None
        try:
            conn, addr = self.sock.accept()
        except BlockingIOError:
            return None
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return conn, f"{addr[0]}:{addr[1]}"

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()


class SerialConnection:
    """A serial file descriptor with the socket calls the serving loop uses."""

    def __init__(self, fd: int):
        self.fd = fd

    def fileno(self) -> int:
        return self.fd

    def setblocking(self, flag: bool) -> None:
        os.set_blocking(self.fd, flag)

    def recv(self, n: int) -> bytes:
        return os.read(self.fd, n)  # EIO (device gone) is an OSError: the loop's disconnect

    def send(self, data) -> int:
        return os.write(self.fd, data)

    def close(self) -> None:
        try:
            os.close(self.fd)
        except OSError:
            pass


class SerialTransport:
    """A serial port (HITL): raw, 8N1, at `serial_baud`."""

    def __init__(self, cfg: ServerConfig):
        self.cfg = cfg
        self._told_missing = False

    def describe(self) -> str:
        return f"serial port {self.cfg.serial_device} at {self.cfg.serial_baud} baud"

    def _open(self) -> int:
        speed = getattr(termios, f"B{self.cfg.serial_baud}", None)
        if speed is None:
            raise OSError(errno.EINVAL, f"unsupported baud rate {self.cfg.serial_baud}")
        fd = os.open(self.cfg.serial_device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            tty.setraw(fd, termios.TCSANOW)  # TCSANOW: keep what the flight controller already sent
            attrs = termios.tcgetattr(fd)
            attrs[4] = attrs[5] = speed
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except termios.error as e:
            os.close(fd)
            raise OSError(errno.ENOTTY, f"{self.cfg.serial_device} is not a serial port ({e})") from None
        return fd

    def bind(self) -> None:
        os.close(self._open())  # fail early on a missing device, a bad baud rate, no permission

    def accept(self, timeout_s: float):
        try:
            fd = self._open()
        except OSError:
            time.sleep(timeout_s)  # not there (yet, or again): a USB device re-enumerating
            return None
        return SerialConnection(fd), self.cfg.serial_device

    def close(self) -> None:
        pass


@dataclass
class ServerStats:
    steps: int = 0
    connections: int = 0
    lockstep_misses: int = 0
    freewheel_steps: int = 0
    disconnects: int = 0
    # lockstep waits once a reply has come (the wait for the first one is the flight stack's start-up)
    max_reply_wait_s: float = 0.0
    reply_wait_total_s: float = 0.0  # wall time spent in those waits, summed
    in_flight_waits: int = 0
    reply_waits_s: list[float] = field(default_factory=list)


def sleep_until(deadline: float, spin_s: float = 0.0003) -> None:
    """Sleep to a perf_counter deadline: a coarse sleep to `spin_s` before it (the kernel may
    oversleep by a fraction of a millisecond), then a spin for microsecond accuracy."""
    while True:
        left = deadline - time.perf_counter()
        if left <= 0:
            return
        if left > spin_s:
            time.sleep(left - spin_s)


RECONNECT_POLICIES = ("resume", "reset")


class PlantServer:
    def __init__(self, plant: Plant, cfg: ServerConfig, log: Callable[[str], None] = print, servo_bus=None,
                 reset: Callable[[], None] | None = None, faults: FaultTimeline | None = None):
        if cfg.on_reconnect not in RECONNECT_POLICIES:
            raise ValueError(f"on_reconnect must be one of {', '.join(RECONNECT_POLICIES)}, got {cfg.on_reconnect!r}")
        self.plant = plant
        self.reset = reset if reset is not None else (lambda: plant.reset("hover"))
        self.faults = faults if faults is not None else FaultTimeline()  # the scenario's [[faults]]
        self.cfg = cfg
        self.servo_bus = servo_bus  # sitl.servo_port.ServoBusPort: the arm on a Dynamixel bus
        self.transport = SerialTransport(cfg) if cfg.serial_device else TcpTransport(cfg)
        self.log = log
        self.stats = ServerStats()
        self.wait = WaitPolicy(cfg.wait_policy, cfg.spin_s)
        self.link = PlantLink(plant.servo_torque_max_nm, plant.step_us, gps_epoch_us=int(time.time() * 1e6),
                              home=(plant.sensor_config.home_lat_deg, plant.sensor_config.home_lon_deg,
                                    plant.sensor_config.home_alt_m))
        self.held_rotor = tuple(plant.data.ctrl[:4].tolist())
        self.held_tau = tuple(plant.data.ctrl[4:6].tolist())
        self._stop = False
        self._flight_start_us: int | None = None
        self._flight_start_wall = 0.0
        self._log_period_us = int(round(1e6 / cfg.log_hz))
        self._rows: list[list[float]] = []
        self._viewer = None
        self._bound = False

    # -- setup --------------------------------------------------------------------------------
    def bind(self) -> None:
        self.transport.bind()
        self._bound = True

    def stop(self) -> None:
        self._stop = True

    def open_viewer(self) -> bool:
        if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
            return False
        import mujoco.viewer

        self._viewer = mujoco.viewer.launch_passive(self.plant.model, self.plant.data)
        return True

    # -- main loop ----------------------------------------------------------------------------
    def serve(self) -> None:
        if not self._bound:
            self.bind()
        self.log(f"simulator: waiting for a flight stack on {self.transport.describe()}")
        try:
            while not self._stop:
                got = self.transport.accept(0.2)
                if got is None:
                    continue
                conn, who = got
                self.stats.connections += 1
                if self.stats.connections > 1 and self.cfg.on_reconnect == "reset":
                    self.reset()
                    self.held_rotor = tuple(self.plant.data.ctrl[:4].tolist())
                    self.held_tau = tuple(self.plant.data.ctrl[4:6].tolist())
                    self.log("simulator: vehicle reset to its start for the new flight stack (--on-reconnect reset)")
                self.log(f"simulator: flight stack connected from {who}")
                self._serve_client(conn)
                conn.close()
                if not self._stop:
                    self.stats.disconnects += 1
                    kept = "kept" if self.cfg.on_reconnect == "resume" else "to be reset"
                    self.log(f"simulator: flight stack disconnected; vehicle state {kept}, stepping stopped, "
                             "waiting for a new connection")
        finally:
            self.transport.close()
            self._close_viewer()
            self.write_record()

    def _close_viewer(self) -> None:
        if self._viewer is not None:
            self._viewer.close()
            while self._viewer.is_running():
                time.sleep(0.05)
            self._viewer = None

    def _serve_client(self, conn: socket.socket) -> None:
        link, plant, cfg = self.link, self.plant, self.cfg
        link.new_connection()
        conn.setblocking(False)
        sel = selectors.DefaultSelector()
        sel.register(conn, selectors.EVENT_READ)
        last_view = 0.0
        # After a reconnection the plant waits for the new stack's first reply (no freewheel).
        wait_first = cfg.wait_first_actuator or self.stats.connections > 1
        try:
            if wait_first and not self._await_hello(conn, sel):
                return
            # Everything a step reads that cannot change within a connection, bound once: the
            # step's own work (sample, pack, wait, apply, advance) is the lockstep critical path,
            # so a flight without faults, servo bus, recording or viewer pays for none of them.
            perf = time.perf_counter
            select_, recv, send = sel.select, conn.recv, self._send
            stats, waiter = self.stats, self.wait
            faults = self.faults if self.faults else None
            bus = self.servo_bus
            timeout_s = cfg.lockstep_timeout_s
            record = cfg.record_path is not None
            log_period_us = self._log_period_us
            duration_us = None if cfg.duration_s is None else int(round(cfg.duration_s * 1e6))
            speed = cfg.speed_factor
            wall0 = perf()
            sim0_us = plant.time_us
            while not self._stop:
                if faults is not None:
                    faults.before_sample(plant, plant.time_us)
                    while faults.log:
                        self.log(f"simulator: {faults.log.pop(0)[1]}")
                s = plant.sample()
                if faults is not None:
                    s = faults.sample(s)
                if bus is not None:  # the joints are the servos': on the bus, not in the HIL stream
                    bus.publish(s.time_us + HIL_TIME_ORIGIN_US, s.truth.q_rad, s.truth.qdot_rad_s)
                    s = s._replace(joints=None)
                if not send(conn, link.sample_bytes(s)):
                    return
                expected = link.last_sample_time_usec
                in_flight = link.got_first_actuator
                lockstep = in_flight or wait_first
                t_wait = perf()
                # no deadline while waiting for the first reply (wait-first); a freewheel step
                # only looks at what has arrived (deadline now)
                deadline = None if (wait_first and not link.got_first_actuator) else (
                    t_wait + timeout_s if lockstep else t_wait)
                matched = False
                window = waiter.window_s() if lockstep else 0.0
                spin_until = t_wait + window
                spinning = window > 0.0
                while True:
                    if spinning:  # poll the socket without sleeping, until the window ends
                        if perf() >= spin_until:
                            spinning = False
                            waiter.spun(False)
                            continue
                        try:
                            data = recv(65536)
                        except (BlockingIOError, InterruptedError):
                            data = None
                        except OSError:
                            return
                    else:
                        if deadline is None:
                            timeout = 0.2  # wait-first: poll so a stop request is seen
                        else:
                            timeout = deadline - perf()
                            if timeout < 0.0:
                                timeout = 0.0
                        data = None
                        if select_(timeout):
                            try:
                                data = recv(65536)
                            except (BlockingIOError, InterruptedError):
                                pass
                            except OSError:
                                return
                    if data is not None:
                        if not data:
                            return  # the client closed the connection
                        for cmd in link.receive(data):
                            self.held_rotor, self.held_tau = cmd.rotor_cmd, cmd.joint_tau_nm
                            if cmd.time_usec == expected:
                                matched = True
                        out = link.take_outbox()
                        if out and not send(conn, out):
                            return
                    if matched or self._stop:
                        if spinning:
                            waiter.spun(True)
                        break
                    if deadline is not None and perf() >= deadline:
                        break
                if self._stop:
                    return
                if lockstep:
                    if in_flight:
                        waited = perf() - t_wait
                        if waited > stats.max_reply_wait_s:
                            stats.max_reply_wait_s = waited
                        stats.reply_wait_total_s += waited
                        stats.in_flight_waits += 1
                    if not matched:
                        stats.lockstep_misses += 1
                        if stats.lockstep_misses in (1, 10, 100) or stats.lockstep_misses % 1000 == 0:
                            self.log(f"simulator: no actuator reply within {timeout_s:.3f} s "
                                     f"({stats.lockstep_misses} misses so far); stepping with the last commands")
                else:
                    stats.freewheel_steps += 1
                t_us = s.time_us
                flight_start_us = self._flight_start_us
                if flight_start_us is None and link.got_first_actuator:
                    self._flight_start_us = flight_start_us = t_us
                    self._flight_start_wall = perf()
                if flight_start_us is not None:
                    if record and t_us % log_period_us == 0:
                        self._rows.append(plant_row(t_us + HIL_TIME_ORIGIN_US, s.truth))  # the clock the autopilot sees
                    if duration_us is not None and t_us - flight_start_us >= duration_us:
                        self.log(f"simulator: {cfg.duration_s:g} s of flight simulated, stopping")
                        self._stop = True
                        return
                if faults is None and bus is None:
                    plant.apply(self.held_rotor, self.held_tau)
                else:
                    tau = self.held_tau
                    if bus is not None:
                        bus.wait_command(timeout_s)
                        tau = bus.torques_nm()
                    if faults is not None:
                        plant.apply(*faults.actuators(plant.time_us, self.held_rotor, tau))
                    else:
                        plant.apply(self.held_rotor, tau)
                plant.advance()
                stats.steps += 1
                if self._viewer is not None:
                    now = perf()
                    if now - last_view > 1 / 60:
                        if not self._viewer.is_running():
                            self._stop = True
                        self._viewer.sync()
                        last_view = now
                # pacing: speed 0 (lockstep-max) runs as fast as the replies come, but real time
                # while freewheeling before the first reply
                pace = speed if speed > 0 else (0.0 if link.got_first_actuator else 1.0)
                if pace > 0:
                    sleep_until(wall0 + (plant.time_us - sim0_us) * 1e-6 / pace, cfg.pace_spin_s)
        finally:
            sel.close()

    def _await_hello(self, conn: socket.socket, sel, timeout_s: float = 5.0) -> bool:
        """Wait-first mode: read the client's opening HEARTBEAT (and the requests sent with it,
        e.g. for ground truth) before the first sample, so that sample already honours them."""
        link = self.link
        heartbeats = link.stats.heartbeats
        deadline = time.perf_counter() + timeout_s
        while link.stats.heartbeats == heartbeats and not self._stop:
            left = deadline - time.perf_counter()
            if left <= 0:
                return True  # a client that does not say hello is served anyway
            if sel.select(min(left, 0.2)):
                try:
                    data = conn.recv(65536)
                except (BlockingIOError, InterruptedError):
                    continue
                except OSError:
                    return False
                if not data:
                    return False
                link.receive(data)
                out = link.take_outbox()
                if out and not self._send(conn, out):
                    return False
        return not self._stop

    def _send(self, conn: socket.socket, data: bytes) -> bool:
        try:  # a step's frames fit in the socket buffer: one send, no memoryview
            n = conn.send(data)
            if n == len(data):
                return True
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError:
            return False
        view = memoryview(data)[n:]
        while view:
            try:
                n = conn.send(view)
            except (BlockingIOError, InterruptedError):
                time.sleep(0.0005)  # the socket buffer is full: let the client drain it
                continue
            except OSError:
                return False
            view = view[n:]
        return True

    def write_record(self) -> None:
        path = self.cfg.record_path
        if path is None:
            return
        rows = np.array(self._rows, dtype=float).reshape(-1, len(PLANT_COLUMNS))
        with open(path, "wb") as f:
            np.save(f, rows)

    def flight_rtf(self) -> float | None:
        """Simulated over wall time since the first actuator reply (the lockstep part of the run)."""
        if self._flight_start_us is None:
            return None
        wall = time.perf_counter() - self._flight_start_wall
        return (self.plant.time_us - self._flight_start_us) * 1e-6 / wall if wall > 0 else None

    def summary(self) -> str:
        st = self.stats
        rtf = self.flight_rtf()
        wait = f"mean reply wait {st.reply_wait_total_s / st.in_flight_waits * 1e6:.0f} us, " \
            if st.in_flight_waits else ""
        return (f"simulator: {'%.1fx real time in flight, ' % rtf if rtf else ''}{wait}{st.steps} steps, {st.connections} connection(s), {st.lockstep_misses} lockstep "
                f"misses, {st.freewheel_steps} freewheel steps, {self.link.bad_frames} bad frames skipped, "
                f"{self.link.stats.stale_actuator_msgs} stale replies; {self.wait.summary()}")

