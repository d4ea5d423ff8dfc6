"""Link endpoints named by URI, so the same process runs against a simulator or hardware.

    tcp:HOST:PORT          connect to a TCP server (the PX4 simulator API: the plant listens),
                           retrying until it accepts
    tcpin:HOST:PORT        listen and accept one client
    udp:HOST:PORT          bind HOST:PORT and answer whoever sends first (PX4's UDP simulator mode)
    udpout:HOST:PORT       send to HOST:PORT from an ephemeral port, read the replies
    serial:DEVICE:BAUD     a serial port (termios, 8N1, raw)

Endpoints move bytes only. `recv(timeout_s)` returns b"" on a closed stream, None on timeout.
"""

from __future__ import annotations

import os
import select
import socket
import time
from dataclasses import dataclass
from typing import Callable

from mavlink_dialect.lockstep import WaitPolicy

SCHEMES = ("tcp", "tcpin", "udp", "udpout", "serial")


class EndpointError(ValueError):
    pass


@dataclass(frozen=True)
class Uri:
    scheme: str
    host: str
    port: int  # baud rate for serial

    def __str__(self) -> str:
        return f"{self.scheme}:{self.host}:{self.port}"

    @property
    def is_stream(self) -> bool:
        return self.scheme in ("tcp", "tcpin", "serial")


def parse_uri(text: str) -> Uri:
    scheme, sep, rest = text.partition(":")
    if not sep or scheme not in SCHEMES:
        raise EndpointError(f"bad endpoint {text!r}: expected one of {', '.join(s + ':...' for s in SCHEMES)}")
    host, sep, port = rest.rpartition(":")
    if not sep or not host:
        raise EndpointError(f"bad endpoint {text!r}: expected {scheme}:{'DEVICE:BAUD' if scheme == 'serial' else 'HOST:PORT'}")
    try:
        n = int(port)
    except ValueError:
        raise EndpointError(f"bad endpoint {text!r}: {port!r} is not a number") from None
    if scheme != "serial" and not (0 < n < 65536):
        raise EndpointError(f"bad endpoint {text!r}: port {n} out of range")
    return Uri(scheme, host, n)


class Endpoint:
    def fileno(self) -> int:
        raise NotImplementedError

    def send(self, data: bytes) -> None:
        raise NotImplementedError

    def recv(self, timeout_s: float | None) -> bytes | None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError


class SocketEndpoint(Endpoint):
    """A socket. With a `wait` policy (lockstep links, mavlink_dialect/lockstep.py) `recv` may poll
    without blocking for the policy's window before it sleeps in select: waking a sleeping process
    costs a few microseconds here, a spin less, but only while the peer runs on another CPU."""

    def __init__(self, sock: socket.socket, peer=None, stream: bool = True, wait: WaitPolicy | None = None):
        self.sock = sock
        self.peer = peer
        self.stream = stream
        self.wait = wait

    def fileno(self) -> int:
        return self.sock.fileno()

    def send(self, data: bytes) -> None:
        if self.stream:
            self.sock.sendall(data)
        elif self.peer is not None:
            self.sock.sendto(data, self.peer)

    def _spin(self, window_s: float) -> bytes | None:
        end = time.perf_counter() + window_s
        sock = self.sock
        while True:
            try:
                if self.stream:
                    return sock.recv(65536, socket.MSG_DONTWAIT)
                data, self.peer = sock.recvfrom(65536, socket.MSG_DONTWAIT)
                return data
            except (BlockingIOError, InterruptedError):
                if time.perf_counter() >= end:
                    return None
            except (ConnectionResetError, BrokenPipeError):
                return b""

    def recv(self, timeout_s: float | None) -> bytes | None:
        wait = self.wait
        if wait is not None:
            window = wait.window_s()
            if window > 0.0:
                data = self._spin(window)
                wait.spun(data is not None)
                if data is not None:
                    return data
        r, _, _ = select.select([self.sock], [], [], timeout_s)
        if not r:
            return None
        if self.stream:
            try:
                return self.sock.recv(65536)
            except (ConnectionResetError, BrokenPipeError):
                return b""
        data, addr = self.sock.recvfrom(65536)
        self.peer = addr  # answer whoever talks to us (PX4's UDP simulator rule)
        return data

    def close(self) -> None:
        self.sock.close()


class SerialEndpoint(Endpoint):
    def __init__(self, device: str, baud: int):
        import termios
        import tty

        self.fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(self.fd)
        attrs = termios.tcgetattr(self.fd)
        speed = getattr(termios, f"B{baud}", None)
        if speed is None:
            os.close(self.fd)
            raise EndpointError(f"unsupported baud rate {baud}")
        attrs[4] = attrs[5] = speed
        termios.tcsetattr(self.fd, termios.TCSANOW, attrs)

    def fileno(self) -> int:
        return self.fd

    def send(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            try:
                view = view[os.write(self.fd, view):]
            except BlockingIOError:
                select.select([], [self.fd], [], 0.1)

    def recv(self, timeout_s: float | None) -> bytes | None:
        r, _, _ = select.select([self.fd], [], [], timeout_s)
        if not r:
            return None
        try:
            return os.read(self.fd, 4096)
        except BlockingIOError:
            return None

    def close(self) -> None:
        os.close(self.fd)


def open_endpoint(uri: Uri, on_wait: Callable[[str], None] | None = None,
                  should_stop: Callable[[], bool] = lambda: False, retry_s: float = 0.5,
                  on_idle: Callable[[], None] | None = None) -> Endpoint | None:
    """Open an endpoint; `tcp:` retries until the server accepts (or `should_stop()`), telling
    `on_wait` once; `on_idle()` runs between tries (at least every `retry_s`: the process keeps its
    ground links alive while it waits). Returns None if stopped while waiting."""
    if uri.scheme == "tcp":
        told = False
        while not should_stop():
            if on_idle is not None:
                on_idle()
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            try:
                s.connect((uri.host, uri.port))
                return SocketEndpoint(s)
            except OSError:
                s.close()
                if not told and on_wait is not None:
                    on_wait(f"waiting for the simulator to accept the connection on TCP port {uri.port}")
                    told = True
                time.sleep(retry_s)
        return None
    if uri.scheme == "tcpin":
        srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind((uri.host, uri.port))
        srv.listen(1)
        if on_wait is not None:
            on_wait(f"waiting for a connection on TCP port {uri.port}")
        while not should_stop():
            if on_idle is not None:
                on_idle()
            r, _, _ = select.select([srv], [], [], 0.2)
            if r:
                conn, _ = srv.accept()
                srv.close()
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                return SocketEndpoint(conn)
        srv.close()
        return None
    if uri.scheme == "udp":
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind((uri.host, uri.port))
        return SocketEndpoint(s, stream=False)
    if uri.scheme == "udpout":
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        return SocketEndpoint(s, peer=(uri.host, uri.port), stream=False)
    return SerialEndpoint(uri.host, uri.port)
