"""The lockstep link's floor: what one sensor step costs across two processes when neither side
computes anything but the link itself.

Lockstep is a serial chain: physics, sample, HIL_SENSOR out, the flight stack's controllers,
HIL_ACTUATOR_CONTROLS back, physics again. In one process the chain is the in-process run's step
(physics + controllers). Across two processes the same chain also carries the link: pack, send,
the peer's wake-up, receive, parse, in both directions. So no lockstep run can step faster than
in-process step + link floor, and lockstep / in-process can never exceed

    in-process step / (in-process step + link floor)

This measures the floor two ways, with the plant half here and the flight-stack half in a child
process, over TCP loopback as the simulator API runs:
- `bytes`: one step's real frames and a real reply, sent and received as opaque bytes (the socket
  calls and the peer's wake-up alone: what any Python pair pays);
- `codec`: the plant packs the step with this project's PlantLink (the paper scenario's
  SIM_GROUND_TRUTH + HIL_SENSOR) and parses the reply; the child parses with SimFrames, reads the
  clock and packs HIL_ACTUATOR_CONTROLS as the autopilot's SimLink does. No sensor models, no
  checks, no controllers.
Both sides spin on their socket (the fastest wait on two idle CPUs) or block (`wait="block"`, the
choice when both share one CPU).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

from mavlink_dialect import Codec, mavlink
from mavlink_dialect.simframes import SimFrames
from sitl.sensors import SensorRates

SENSOR_STEP_US = 1_000_000 // SensorRates().imu_hz  # one lockstep step of simulated time
_ACT = mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
_SENSOR = mavlink.MAVLINK_MSG_ID_HIL_SENSOR


def _recv(sock: socket.socket, spin: bool) -> bytes:
    if not spin:
        data = sock.recv(65536)
        if not data:
            raise ConnectionError("peer closed")
        return data
    while True:
        try:
            data = sock.recv(65536, socket.MSG_DONTWAIT)
        except BlockingIOError:
            continue
        if not data:
            raise ConnectionError("peer closed")
        return data


def _connect(port: int) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", port))
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return sock


def peer(port: int, mode: str, spin: bool, cpu: int | None) -> None:
    """The flight-stack half: answer every step until the plant closes."""
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    sock = _connect(port)
    frames = SimFrames(Codec(1, 1), (_SENSOR, mavlink.MAVLINK_MSG_ID_SIM_GROUND_TRUTH, _ACT))
    pack = frames.packer(_ACT)
    controls = [0.5] * 4 + [0.0] * 12
    reply = pack(time_usec=1, controls=controls, mode=mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, flags=1)
    try:
        while True:
            data = _recv(sock, spin)
            if mode == "bytes":
                sock.sendall(reply)
                continue
            t = None
            for msg in frames.parse(data):
                if msg.get_msgId() == _SENSOR:
                    t = msg.time_usec
            if t is not None:
                sock.sendall(pack(time_usec=t, controls=controls, mode=mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                  flags=1))
    except (ConnectionError, OSError):
        pass


def measure(mode: str, steps: int = 20000, wait: str = "spin", cpus: tuple[int, int] | None = None) -> float:
    """Mean wall time of one step's exchange in microseconds (`mode` bytes or codec, module
    docstring); `cpus` pins (plant half, flight-stack half)."""
    from sitl.hil import PlantLink
    from sitl.plant import Plant
    from sitl.sensors import SensorConfig

    spin = wait == "spin"
    plant = Plant("paper", seed=0, sensors=SensorConfig(gps_enabled=False, mocap_enabled=False))
    plant.reset("hover")
    link = PlantLink(plant.servo_torque_max_nm, plant.step_us)
    # what the paper scenario's autopilot asks for: the truth every step, no encoders
    link.intervals_us[mavlink.MAVLINK_MSG_ID_SIM_GROUND_TRUTH] = 1
    link.sensor_streams_off.add(mavlink.MAVLINK_MSG_ID_ARM_JOINT_STATE)
    sample = plant.sample()
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]
    old_affinity = os.sched_getaffinity(0)
    conn = None
    child = subprocess.Popen([sys.executable, __file__, str(port), mode, wait,
                              "" if cpus is None else str(cpus[1])],
                             cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    try:
        srv.settimeout(30)
        conn, _ = srv.accept()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        if cpus is not None:
            os.sched_setaffinity(0, {cpus[0]})
        frames = [link.sample_bytes(sample._replace(time_us=k * plant.step_us)) for k in range(2)]
        warm = min(1000, steps // 10)
        t0 = 0.0
        for k in range(warm + steps):
            if k == warm:
                t0 = time.perf_counter()
            if mode == "bytes":
                conn.sendall(frames[k & 1])
                _recv(conn, spin)
            else:
                conn.sendall(link.sample_bytes(sample._replace(time_us=k * plant.step_us)))
                while not link.receive(_recv(conn, spin)):
                    pass
        return (time.perf_counter() - t0) / steps * 1e6
    finally:
        os.sched_setaffinity(0, old_affinity)
        srv.close()
        if conn is not None:
            conn.close()
        child.wait(timeout=10)


if __name__ == "__main__":
    sys.path.insert(0, os.getcwd())
    peer(int(sys.argv[1]), sys.argv[2], sys.argv[3] == "spin", int(sys.argv[4]) if sys.argv[4] else None)
