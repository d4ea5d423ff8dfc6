"""A ground-station session with one vehicle: the I/O loop around the sans-IO parts.

    with Session.open("udpin://0.0.0.0:14550", sysid=None, tlog=None) as s:
        s.connect(timeout_s=5)                    # the first autopilot HEARTBEAT (of --sysid if given)
        s.run(CommandTransaction(...))            # drive a gcs.protocol transaction to its end
        s.wait_for(lambda msg: ..., 30, "what")   # until a message from the vehicle satisfies a test

The session sends from sysid 255 / compid 190 (QGroundControl's), a GCS HEARTBEAT at 1 Hz while it
is connected, keeps `state` (gcs.state.VehicleState) current, and, with a `TlogWriter`, records every
frame it receives and every frame it sends (SETUP_SIGNING excepted: it carries the key, and QGC leaves
it out of its logs too). Failures raise `SessionError` (one line for the user).

With a signing ``key`` every frame sent is signed (timestamp: the wall clock in MAVLink's 10 us units,
never going back; link id: this process's, so that two ground-station processes never share a stream)
and, ``strict`` (the default), every frame received must verify with the key, PX4's unsigned allowlist
excepted, as a vehicle would check ours. ``strict=False`` takes every frame and leaves the verdict in
``msg._signed`` (what `amv-gcs signing` needs to see a vehicle without the key).
"""

from __future__ import annotations

import time
import os
from typing import Callable

from mavlink_dialect import REJECT_BAD_SIGNATURE, REJECT_UNSIGNED, Codec, mavlink, signing_timestamp

from autopilot.mavlink.signing import UNSIGNED_ALLOWED

from gcs.links import Transport, Url, open_transport, parse_url
from gcs.protocol import GCS_COMPID, GCS_SYSID, Transaction
from gcs.state import LINK_TIMEOUT_S, VehicleState
from gcs.tlog import TlogWriter

M = mavlink
HEARTBEAT_PERIOD_S = 1.0
_VEHICLE_TYPES_EXCLUDED = (M.MAV_TYPE_GCS, M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_TYPE_GIMBAL, M.MAV_TYPE_CAMERA)


class SessionError(Exception):
    """The vehicle did not answer, refused, or the link failed."""


class NoVehicle(SessionError):
    pass


class SigningMismatch(SessionError):
    """The vehicle does not sign with our key: commands would be refused, or go unconfirmed."""


def is_autopilot_heartbeat(msg) -> bool:
    return (msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == M.MAV_COMP_ID_AUTOPILOT1
            and msg.get_srcSystem() not in (0, GCS_SYSID) and msg.autopilot != M.MAV_AUTOPILOT_INVALID
            and msg.type not in _VEHICLE_TYPES_EXCLUDED)


class Session:
    def __init__(self, transport: Transport, sysid: int | None = None, tlog: TlogWriter | None = None,
                 clock: Callable[[], float] = time.monotonic, key: bytes | None = None, strict: bool = True,
                 wall: Callable[[], float] = time.time):
        self.transport = transport
        self.url: Url = transport.url
        self.want_sysid = sysid
        self.tlog = tlog
        self.clock = clock
        self.wall = wall
        self.codec = Codec(GCS_SYSID, GCS_COMPID)
        self.strict = strict
        self.signing = None  # pymavlink MAVLinkSigning while a key is in use
        self.link_id = os.getpid() & 0xFF
        self.rejected_from_vehicle = {REJECT_UNSIGNED: 0, REJECT_BAD_SIGNATURE: 0}
        self.use_key(key)
        self.sysid: int | None = None
        self.state: VehicleState | None = None
        self.peers: dict[int, object] = {}  # sysid -> address the vehicle sends from
        self.others: set[int] = set()  # autopilot sysids heard that are not ours
        self._next_heartbeat = 0.0
        self.sent = 0
        self.received = 0

    @classmethod
    def open(cls, url: str | Url, sysid: int | None = None, tlog: TlogWriter | None = None,
             key: bytes | None = None, strict: bool = True) -> "Session":
        u = parse_url(url) if isinstance(url, str) else url
        return cls(open_transport(u), sysid=sysid, tlog=tlog, key=key, strict=strict)

    # -- signing -------------------------------------------------------------------------------
    def use_key(self, key: bytes | None) -> None:
        """Sign (and, strict, check) with ``key`` from now on; None: unsigned."""
        if key is None:
            self.codec.disable_signing()
            self.signing = None
            return
        state = mavlink.MAVLinkSigning()
        state.secret_key = bytes(key)
        state.timestamp = signing_timestamp(self.wall())
        if self.signing is not None:  # the same streams (and never an older timestamp) across a key change
            state.stream_timestamps = self.signing.stream_timestamps
            state.timestamp = max(state.timestamp, self.signing.timestamp)
        allow = UNSIGNED_ALLOWED.__contains__ if self.strict else _any_message
        self.codec.enable_signing(state, self.link_id, allow, self._rejected)
        self.signing = state

    def _rejected(self, reason: str, msg_id: int, src_system: int, src_component: int) -> None:
        if src_system in (self.sysid, self.want_sysid) or (self.sysid is None and self.want_sysid is None):
            if reason in self.rejected_from_vehicle:
                self.rejected_from_vehicle[reason] += 1

    def signing_hint(self) -> str:
        """Why the vehicle may not be answering, if signing explains it ('' otherwise)."""
        st = self.state
        if self.signing is None:
            if st is not None and st.signed_frames:
                return " (the vehicle signs its messages, so it refuses unsigned commands: give --key-file)"
            return ""
        bad, unsigned = self.rejected_from_vehicle[REJECT_BAD_SIGNATURE], self.rejected_from_vehicle[REJECT_UNSIGNED]
        if bad:
            return (f" ({bad} frames from the vehicle failed the signature check: it has another key, so it refuses "
                    "ours too)")
        if unsigned and not self.codec.signed_accepted:
            return " (the vehicle does not sign: it has no key; `amv-gcs signing setup` installs this one)"
        return ""

    def __enter__(self) -> "Session":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.transport.close()
        if self.tlog is not None:
            self.tlog.close()

    # -- sending -------------------------------------------------------------------------------
    def send(self, msg) -> None:
        if self.signing is not None:  # MAVLink: at least the clock, and always increasing
            self.signing.timestamp = max(self.signing.timestamp, signing_timestamp(self.wall()))
        data = self.codec.pack(msg)
        peer = self.peers.get(self.sysid) if self.sysid is not None else None
        if not self.transport.can_send(peer):
            return
        self.transport.send(data, peer)
        self.sent += 1
        if self.tlog is not None and msg.get_msgId() != M.MAVLINK_MSG_ID_SETUP_SIGNING:
            self.tlog.write(data, sent=True)

    def send_all(self, msgs) -> None:
        for m in msgs:
            self.send(m)

    def _heartbeat(self, now: float) -> None:
        if now < self._next_heartbeat:
            return
        if self.sysid is None and self.url.kind == "udpin":
            return  # nobody to send to yet
        self._next_heartbeat = now + HEARTBEAT_PERIOD_S
        self.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE, 3))

    # -- receiving -----------------------------------------------------------------------------
    def pump(self, timeout_s: float) -> list:
        """Receive for at most ``timeout_s`` (returns after the first batch); the messages of our vehicle."""
        now = self.clock()
        self._heartbeat(now)
        wait = timeout_s if self.sysid is None and self.url.kind == "udpin" else \
            max(0.0, min(timeout_s, self._next_heartbeat - now))
        out = []
        for data, peer, final in self.transport.recv(wait):
            for msg in self.codec.parse(data, final=final):
                self.received += 1
                if self.tlog is not None and msg.get_msgId() != M.MAVLINK_MSG_ID_SETUP_SIGNING:
                    self.tlog.write(msg.get_msgbuf(), sent=False)
                src = msg.get_srcSystem()
                if peer is not None and src not in (0, GCS_SYSID):
                    self.peers[src] = peer
                if self.sysid is None:
                    if is_autopilot_heartbeat(msg):
                        if self.want_sysid is None or src == self.want_sysid:
                            self._adopt(src)
                        else:
                            self.others.add(src)
                    if self.sysid is None:
                        continue
                if src != self.sysid:
                    if is_autopilot_heartbeat(msg):
                        self.others.add(src)
                    continue
                self.state.update(msg, self.clock())
                out.append(msg)
        self._heartbeat(self.clock())
        return out

    def _adopt(self, sysid: int) -> None:
        self.sysid = sysid
        self.state = VehicleState(sysid)
        self._next_heartbeat = 0.0

    def connect(self, timeout_s: float) -> VehicleState:
        """Wait for the vehicle's autopilot HEARTBEAT."""
        deadline = self.clock() + timeout_s
        while self.sysid is None:
            left = deadline - self.clock()
            if left <= 0:
                raise NoVehicle(self._no_vehicle_text(timeout_s))
            self.pump(min(left, 0.2))
        # The adopting heartbeat itself went through the state only if pump saw it after adoption.
        while self.state.heartbeat is None and self.clock() < deadline:
            self.pump(0.1)
        hb = self.state.heartbeat
        if self.signing is not None and self.strict and hb is not None and not getattr(hb, "_signed", False):
            # Heartbeats pass unsigned (PX4's allowlist); nothing else of this vehicle would. Stop before a
            # command goes out that it might carry out while its answer is refused here.
            if hb._header.incompat_flags & 0x01:
                raise SigningMismatch(f"vehicle {self.sysid} signs with another key than --key-file's: it refuses "
                                      "our commands and we its answers")
            raise SigningMismatch(f"vehicle {self.sysid} does not sign its messages (it has no key), so its answers "
                                  "cannot be checked: `amv-gcs signing setup` installs the key, or leave out --key-file")
        self._heartbeat(self.clock())
        return self.state

    def _no_vehicle_text(self, timeout_s: float) -> str:
        where = f"on {self.url}"
        if self.want_sysid is not None:
            heard = f" (heard {', '.join(map(str, sorted(self.others)))})" if self.others else ""
            return f"no vehicle with sysid {self.want_sysid} {where} within {timeout_s:g} s{heard}"
        return f"no vehicle {where} within {timeout_s:g} s"

    def check_link(self) -> None:
        now = self.clock()
        if self.state is not None and self.state.last_heartbeat is not None and \
                now - self.state.last_heartbeat > LINK_TIMEOUT_S:
            raise SessionError(f"lost vehicle {self.sysid}: no HEARTBEAT for {now - self.state.last_heartbeat:.1f} s")

    # -- driving the protocols -----------------------------------------------------------------
    def run(self, txn: Transaction, on_progress: Callable[[Transaction], None] | None = None) -> Transaction:
        """Drive ``txn`` until it is done; raise SessionError with its error if it failed."""
        self.send_all(txn.start(self.clock()))
        while not txn.done:
            now = self.clock()
            wait = 0.05 if txn.deadline is None else max(0.0, min(0.05, txn.deadline - now))
            for msg in self.pump(wait):
                self.send_all(txn.handle(msg, self.clock()))
                if txn.done:
                    break
            if not txn.done:
                self.send_all(txn.poll(self.clock()))
            if on_progress is not None:
                on_progress(txn)
            self.check_link()
        if txn.error:
            raise SessionError(txn.error + self.signing_hint())
        return txn

    def wait_for(self, test: Callable[[object], bool], timeout_s: float, what: str,
                 on_message: Callable[[object], None] | None = None):
        """The first message from the vehicle for which ``test`` is true; SessionError after ``timeout_s``."""
        deadline = self.clock() + timeout_s
        while True:
            left = deadline - self.clock()
            if left <= 0:
                raise SessionError(f"timed out after {timeout_s:g} s waiting for {what}{self.signing_hint()}")
            for msg in self.pump(min(left, 0.1)):
                if on_message is not None:
                    on_message(msg)
                if test(msg):
                    return msg
            self.check_link()

    def listen(self, duration_s: float | None, on_message: Callable[[object], None] | None = None,
               should_stop: Callable[[], bool] = lambda: False) -> None:
        """Receive (and record) for ``duration_s`` (None: until ``should_stop``)."""
        end = None if duration_s is None else self.clock() + duration_s
        while not should_stop():
            left = 0.1 if end is None else end - self.clock()
            if left <= 0:
                return
            for msg in self.pump(min(left, 0.1)):
                if on_message is not None:
                    on_message(msg)


def _any_message(msg_id: int) -> bool:
    return True
