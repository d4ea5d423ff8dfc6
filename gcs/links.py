"""Connection URLs and the byte transports behind them (the only sockets of the ground station).

Accepted URL forms (MAVSDK style with ``//`` and mavutil style without):

    udpin://HOST:PORT   udpin:HOST:PORT   udp://HOST:PORT   udp:HOST:PORT   listen on HOST:PORT (the GCS
                        default, udpin://0.0.0.0:14550; an empty HOST, as in udp://:14550, means 0.0.0.0)
                        and answer each vehicle at the address its datagrams come from
    udpout://HOST:PORT  udpout:HOST:PORT                                    send to HOST:PORT from an
                        ephemeral port (the vehicle answers there)
    tcp://HOST:PORT     tcp:HOST:PORT     tcpout://HOST:PORT                connect to a TCP server
                        (MAVProxy, mavlink-router, a TCP-serving vehicle)

A transport moves datagrams (UDP) or chunks of a byte stream (TCP); `recv(timeout_s)` returns
``[(bytes, peer, final)]`` where ``final`` says the bytes end a datagram (no frame continues past
them), and `send(data, peer)` writes to a peer (``None``: the only peer of udpout / tcp).
"""

from __future__ import annotations

import select
import socket
from dataclasses import dataclass

SCHEMES = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "tcp": "tcp", "tcpout": "tcp"}
FORMS = "udpin://HOST:PORT, udpout://HOST:PORT or tcp://HOST:PORT"


class LinkError(ValueError):
    """A URL that cannot be used, or a socket that cannot be opened: one line for the user."""


@dataclass(frozen=True)
class Url:
    kind: str  # "udpin", "udpout" or "tcp"
    host: str
    port: int
    text: str  # as the user wrote it

    def __str__(self) -> str:
        return self.text


def parse_url(text: str) -> Url:
    scheme, sep, rest = text.strip().partition(":")
    kind = SCHEMES.get(scheme.lower())
    if not sep or kind is None:
        raise LinkError(f"bad connection URL {text!r}: expected {FORMS}")
    rest = rest[2:] if rest.startswith("//") else rest
    host, sep, port_text = rest.rpartition(":")
    if not sep:
        raise LinkError(f"bad connection URL {text!r}: no port (expected {FORMS})")
    host = host.strip("[]")
    if not host:
        if kind != "udpin":
            raise LinkError(f"bad connection URL {text!r}: {scheme} needs a host")
        host = "0.0.0.0"
    try:
        port = int(port_text)
    except ValueError:
        raise LinkError(f"bad connection URL {text!r}: port {port_text!r} is not a number") from None
    if not 0 < port < 65536:
        raise LinkError(f"bad connection URL {text!r}: port {port} out of range 1..65535")
    return Url(kind, host, port, text)


class Transport:
    url: Url

    def recv(self, timeout_s: float) -> list[tuple[bytes, object, bool]]:
        raise NotImplementedError

    def send(self, data: bytes, peer=None) -> None:
        raise NotImplementedError

    def can_send(self, peer) -> bool:
        """A peer is known to send to (udpin learns peers from what they send)."""
        return True

    def close(self) -> None:
        raise NotImplementedError


def _resolve(url: Url, kind: int) -> tuple[str, int]:
    try:
        info = socket.getaddrinfo(url.host, url.port, socket.AF_INET, kind)
    except socket.gaierror as e:
        raise LinkError(f"{url}: cannot resolve host {url.host!r}: {e.strerror or e}") from None
    return info[0][4][:2]


class _Udp(Transport):
    def __init__(self, url: Url):
        self.url = url
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.remote: tuple[str, int] | None = None
        try:
            if url.kind == "udpin":
                self.sock.bind(_resolve(url, socket.SOCK_DGRAM))
            else:
                self.remote = _resolve(url, socket.SOCK_DGRAM)
                self.sock.bind(("0.0.0.0", 0))
        except LinkError:
            self.sock.close()
            raise
        except OSError as e:
            self.sock.close()
            hint = " (another ground station running?)" if e.errno == 98 else ""
            raise LinkError(f"cannot listen on {url.host}:{url.port}: {e.strerror or e}{hint}") from None

    def recv(self, timeout_s: float):
        out = []
        try:
            ready, _, _ = select.select([self.sock], [], [], max(0.0, timeout_s))
        except InterruptedError:
            return out
        if not ready:
            return out
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ICMP port unreachable reported on a udpout socket
                break
            out.append((data, addr, True))
        return out

    def send(self, data: bytes, peer=None) -> None:
        dest = self.remote if self.url.kind == "udpout" else peer
        if dest is None:
            return
        try:
            self.sock.sendto(data, dest)
        except OSError:
            pass  # UDP: nobody listening, or the buffer is full; the protocols retry

    def can_send(self, peer) -> bool:
        return self.url.kind == "udpout" or peer is not None

    def close(self) -> None:
        self.sock.close()


class _Tcp(Transport):
    def __init__(self, url: Url, connect_timeout_s: float = 5.0):
        self.url = url
        addr = _resolve(url, socket.SOCK_STREAM)
        try:
            self.sock = socket.create_connection(addr, timeout=connect_timeout_s)
        except OSError as e:
            raise LinkError(f"cannot connect to {url.host}:{url.port}: {e.strerror or e}") from None
        self.sock.setblocking(False)
        self.closed = False

    def recv(self, timeout_s: float):
        if self.closed:
            return []
        try:
            ready, _, _ = select.select([self.sock], [], [], max(0.0, timeout_s))
        except InterruptedError:
            return []
        if not ready:
            return []
        try:
            data = self.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError as e:
            raise LinkError(f"{self.url}: connection lost: {e.strerror or e}") from None
        if not data:
            self.closed = True
            raise LinkError(f"{self.url}: connection closed by the other end")
        return [(data, None, False)]

    def send(self, data: bytes, peer=None) -> None:
        try:
            self.sock.sendall(data)
        except OSError as e:
            raise LinkError(f"{self.url}: connection lost: {e.strerror or e}") from None

    def close(self) -> None:
        self.sock.close()


def open_transport(url: Url | str) -> Transport:
    if isinstance(url, str):
        url = parse_url(url)
    return _Tcp(url) if url.kind == "tcp" else _Udp(url)
