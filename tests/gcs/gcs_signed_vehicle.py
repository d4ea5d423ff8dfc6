"""The autopilot's real ground links (Vehicle + GroundLinks + SigningPolicy, no plant) on a UDP socket
thread, for testing signing with `amv-gcs` and pymavlink over real sockets.

    with GroundVehicle(gcs_port, key_file=tmp / "key.bin") as v:   # as amv-autopilot: one "gcs" link
        ...                                                         # sends to 127.0.0.1:gcs_port
        v.policy.rejected, v.vehicle.params["ATT_RP_P"]

It has no flight core input (no estimate, so it never arms), but parameters, missions, commands and
signing behave as in the autopilot process: the same objects, clocked by time.monotonic. Its HEARTBEAT
comes at 10 Hz instead of 1 Hz, to keep the tests that wait for one short.
"""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path

from autopilot.mavlink.signing import KeyStore, SigningPolicy
from autopilot.params import ParamStore
from autopilot.vehicle import Vehicle

POLL_S = 0.01


class GroundVehicle(threading.Thread):
    def __init__(self, gcs_port: int, key_file: Path | None = None, sysid: int = 1,
                 unsigned_link: str | None = None, heartbeat_hz: float = 10.0):
        super().__init__(daemon=True)
        self.gcs = ("127.0.0.1", gcs_port)
        self.policy = SigningPolicy(KeyStore(key_file) if key_file is not None else None, unsigned_link)
        self.vehicle = Vehicle(ParamStore("tuned"), "estimated", system_id=sysid, signing=self.policy)
        self.link = self.vehicle.ground.add_link("gcs", "normal")
        self.link.streams.set_interval(0, int(1e6 / heartbeat_hz))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(POLL_S)
        self.port = self.sock.getsockname()[1]
        self.lock = threading.Lock()  # held while the vehicle handles a datagram or polls
        self._halt = threading.Event()
        self._t0 = time.monotonic()

    def now_us(self) -> int:
        return int((time.monotonic() - self._t0) * 1e6)

    def run(self) -> None:
        next_poll = 0.0
        while not self._halt.is_set():
            try:
                data, _ = self.sock.recvfrom(65536)
            except (socket.timeout, OSError):
                data = None
            with self.lock:
                if data:
                    self.vehicle.ground.receive(self.link, data, self.now_us())
                if time.monotonic() >= next_poll:
                    next_poll = time.monotonic() + POLL_S
                    self.policy.set_unix_time(time.time())
                    for _, out in self.vehicle.ground.poll(self.now_us()).items():
                        try:
                            self.sock.sendto(out, self.gcs)
                        except OSError:
                            pass

    def stop(self) -> None:
        self._halt.set()
        self.join(2)
        self.sock.close()

    def __enter__(self) -> "GroundVehicle":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
