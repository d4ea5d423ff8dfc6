"""The servo bus (`sitl.dynamixel.ServoBus`) on a pseudo-terminal, served by a thread of the plant.

The plant keeps the master side; the companion opens the slave side as it would open a U2D2 or any
USB-RS485 adapter (`/dev/ttyUSB0`), through the path given (a symlink to the slave device, so it is
stable). The thread answers instructions as they arrive; the plant's step calls

    port.publish(time_us, q, qdot)     after each sample (releases reads held for it)
    port.wait_command(timeout_s)       before applying the step's commands (lockstep)
    port.torques_nm()                  the servos' joint torques for the step

The plant keeps the slave side open itself, so the bus survives a companion that closes and reopens it.
"""

from __future__ import annotations

import os
import select
import sys
import threading
import tty
from pathlib import Path

from sitl.dynamixel import ServoBus


class ServoBusPort:
    def __init__(self, bus: ServoBus, link_path: Path | None = None, capture: list | None = None):
        self.bus = bus
        self.capture = capture  # if a list: ("in" | "out", bytes) of all bus traffic, for checking
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        tty.setraw(self.master)
        os.set_blocking(self.master, False)
        self.device = os.ttyname(self._slave)
        self.link_path = link_path
        if link_path is not None:
            link_path = Path(link_path)
            if link_path.is_symlink() or link_path.exists():
                link_path.unlink()
            link_path.symlink_to(self.device)
        self._cond = threading.Condition()
        self._stop = False
        self._thread = threading.Thread(target=self._serve, name="servo-bus", daemon=True)
        self._wake_r, self._wake_w = os.pipe()

    @property
    def path(self) -> str:
        return str(self.link_path) if self.link_path is not None else self.device

    def start(self) -> None:
        # The step's thread spins for the flight stack's reply while it holds the GIL; a short
        # switch interval lets this thread answer the bus within ~0.1 ms instead of 5 ms.
        sys.setswitchinterval(1e-4)
        self._thread.start()

    def close(self) -> None:
        self._stop = True
        os.write(self._wake_w, b"x")
        self._thread.join(2)
        for fd in (self.master, self._slave, self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass
        if self.link_path is not None and Path(self.link_path).is_symlink():
            Path(self.link_path).unlink()

    def _write(self, data: bytes) -> None:
        if data and self.capture is not None:
            self.capture.append(("out", data))
        view = memoryview(data)
        while view:
            try:
                view = view[os.write(self.master, view):]
            except BlockingIOError:
                select.select([], [self.master], [], 0.05)
            except OSError:
                return

    def _serve(self) -> None:
        while not self._stop:
            r, _, _ = select.select([self.master, self._wake_r], [], [], 0.5)
            if self._wake_r in r:
                os.read(self._wake_r, 64)
            if self.master not in r:
                continue
            try:
                data = os.read(self.master, 4096)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:
                continue  # nobody has the slave open for the moment
            with self._cond:  # writes under the lock: the step's thread writes released replies too
                if self.capture is not None:
                    self.capture.append(("in", data))
                self.bus.feed(data)
                self._write(self.bus.take_output())
                self._cond.notify_all()

    # -- the plant's step ------------------------------------------------------------------------
    def publish(self, time_us: int, q_rad, qdot_rad_s) -> None:
        with self._cond:
            self.bus.publish(time_us, q_rad, qdot_rad_s)
            self._write(self.bus.take_output())

    def wait_command(self, timeout_s: float) -> bool:
        """Wait (lockstep) until the master has written this sample's goal. False on a timeout, after
        which the bus stops holding the plant until the master writes again."""
        with self._cond:
            if self._cond.wait_for(lambda: not self.bus.waiting_for_command() or self._stop, timeout_s):
                return True
            self.bus.missed()
            return False

    def torques_nm(self) -> tuple[float, float]:
        with self._cond:
            return self.bus.torques_nm()
