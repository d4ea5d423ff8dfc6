"""MAVLink 2 message signing on the ground links, as PX4 does it. Sans-IO apart from the key file.

    policy = SigningPolicy(KeyStore(path))            # the key (if the file has one) is active at once
    policy.attach("gcs", codec)                       # every ground link's Codec: signs out, checks in
    policy.setup_signing(msg, "gcs", armed, sysid, compid, now_us)   # a SETUP_SIGNING that got through
    out = policy.poll(now_us)                         # STATUSTEXTs and the SIGN_REJ counter, for every link
    policy.set_unix_time(unix_s)                      # the shell's clock (timestamps never lag it)
    policy.checkpoint()                               # persist the timestamp (the shell at exit; poll: 1/min)

PX4's rules (docs "MAVLink Message Signing" and "MAVLink Security Hardening", v1.17;
src/modules/mavlink/mavlink_sign_control.cpp):

- No key: nothing is signed, everything is accepted, and the codecs are left alone (no cost).
- A key: every frame sent on every attached link is signed; a frame received unsigned, wrongly signed
  or replayed is dropped and counted, unless its message is in ``UNSIGNED_ALLOWED`` (PX4's documented
  list, below). One timestamp and one table of (link id, system, component) streams serve all links
  (PX4's global signing streams): a frame accepted on one link is a replay on any other.
- SETUP_SIGNING sets the key when there is none; with a key it must be signed with that key (an
  unsigned one never gets past the codec). An all-zero key and timestamp, signed with the current key,
  removes it. Refused while armed; taken only when addressed to this system and component (or to 0);
  never forwarded. The outcome is announced with a STATUSTEXT (PX4 logs it on its console only).
- The key and timestamp live in one 40-byte file (key, then the timestamp as little-endian uint64), mode
  0600 in a 0700 folder (PX4: /mavlink/mavlink-signing-key.bin on the SD card); a removed key leaves an
  all-zero record, as PX4 writes. A file of any other size is an error, not "no key": the process must
  not silently fly unsigned.

Where this goes beyond PX4 (each a decision, pinned by tests/autopilot/mavlink/test_signing.py):

- Timestamps follow the MAVLink signing guide: at start max(stored, clock); the shell passes its Unix
  clock in (``set_unix_time``) so the timestamp never lags real time, and it is written back at least
  once a minute (PX4 writes it at provisioning and clean shutdown only). So after a restart a recorded
  frame older than a minute is refused (a new stream may be at most 1 minute behind our timestamp).
- Rejections are visible: counters by reason and link, a STATUSTEXT at most every 10 s while they go
  on (``REJECT_TEXT_PERIOD_US``), a NAMED_VALUE_INT ``SIGN_REJ`` (total) at 1 Hz while a key is set, and
  the same texts to ``on_text`` (the process logs them into the flight's ULog).
- ``unsigned_link``: one named link may accept unsigned frames (MAVSDK cannot sign); its outgoing frames
  are still signed (MAVSDK ignores signatures) and SETUP_SIGNING on it still needs the key. The process
  shell refuses it on a link bound to a non-loopback address unless forced, and warns at start.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable

from mavlink_dialect import REJECT_BAD_SIGNATURE, REJECT_REPLAY, REJECT_UNSIGNED, mavlink, signing_timestamp

M = mavlink
KEY_BYTES = 32
RECORD_BYTES = KEY_BYTES + 8
# PX4's documented unsigned-message allowlist (docs "MAVLink Message Signing": accepted unsigned on all
# links), with PX4's reasons. This vehicle acts on HEARTBEAT only (a ground station's feeds the
# data-link-loss failsafe); the other three it does not use.
UNSIGNED_ALLOWED: dict[int, str] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: "system discovery and liveness detection",
    M.MAVLINK_MSG_ID_RADIO_STATUS: "radio link status from SiK radios and other radio modems",
    M.MAVLINK_MSG_ID_ADSB_VEHICLE: "ADS-B traffic information for collision avoidance",
    M.MAVLINK_MSG_ID_COLLISION: "collision threat warnings",
}
REASONS = (REJECT_UNSIGNED, REJECT_BAD_SIGNATURE, REJECT_REPLAY)
REJECT_TEXT_PERIOD_US = 10_000_000
COUNTER_PERIOD_US = 1_000_000
CHECKPOINT_PERIOD_US = 60_000_000
COUNTER_NAME = b"SIGN_REJ"


class KeyStoreError(Exception):
    """A key file that cannot be read or written: one line for the user."""


def write_private(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` readable by the owner only (0600, the folder 0700 if created), atomically:
    a temporary file, fsync, rename. Raises KeyStoreError."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        tmp.unlink(missing_ok=True)
        fd = os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600)
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise KeyStoreError(f"cannot write {path}: {e.strerror or e}") from None


def readable_by_others(path: Path) -> bool:
    try:
        return bool(os.stat(path).st_mode & 0o077)
    except OSError:
        return False


class KeyStore:
    """The vehicle's key file: 32 bytes of key, then the signing timestamp (uint64, little-endian)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)

    def load(self) -> tuple[bytes | None, int]:
        """(key, timestamp); (None, 0) without a file or with the all-zero record of a removed key."""
        try:
            data = self.path.read_bytes()
        except FileNotFoundError:
            return None, 0
        except OSError as e:
            raise KeyStoreError(f"cannot read the signing key file {self.path}: {e.strerror or e}") from None
        if len(data) != RECORD_BYTES:
            raise KeyStoreError(f"signing key file {self.path} has {len(data)} bytes, expected {RECORD_BYTES} "
                                "(32-byte key, 8-byte timestamp): delete it to disable signing")
        key, timestamp = data[:KEY_BYTES], int.from_bytes(data[KEY_BYTES:], "little")
        if key == bytes(KEY_BYTES) and timestamp == 0:
            return None, 0
        return key, timestamp

    def save(self, key: bytes | None, timestamp: int) -> None:
        rec = (key or bytes(KEY_BYTES)) + int(timestamp if key else 0).to_bytes(8, "little")
        write_private(self.path, rec)


class SigningPolicy:
    def __init__(self, store: KeyStore | None = None, unsigned_link: str | None = None):
        """``store`` None: a key set by SETUP_SIGNING lives in memory only (and the STATUSTEXT says so)."""
        self.store = store
        self.unsigned_link = unsigned_link
        self.state = M.MAVLinkSigning()  # pymavlink's: key, timestamp, streams; shared by every codec
        self.codecs: dict[str, tuple[object, int]] = {}  # link name -> (codec, link id)
        self.rejected = {r: 0 for r in REASONS}
        self.rejected_by_link: dict[str, int] = {}
        self.last_rejected: tuple[str, int, int, int, str] | None = None  # reason, msg id, sys, comp, link
        self.on_text: Callable[[int, int, str], None] | None = None  # (now_us, severity, text)
        self._texts: list[tuple[int, str]] = []
        self._reported = 0  # rejections already put into a STATUSTEXT
        self._next_text_us = 0
        self._next_counter_us = 0
        self._next_checkpoint_us = CHECKPOINT_PERIOD_US
        self._saved_timestamp = 0
        self._clock_timestamp = 0  # signing_timestamp of the last set_unix_time
        key, timestamp = store.load() if store is not None else (None, 0)
        if key is not None:
            self.state.secret_key = key
            self.state.timestamp = timestamp
            self._saved_timestamp = timestamp

    # -- state ---------------------------------------------------------------------------------
    @property
    def active(self) -> bool:
        return self.state.secret_key is not None

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    def attach(self, name: str, codec) -> None:
        """Sign and check ``codec`` (a link's mavlink_dialect.Codec) whenever a key is set. Link ids count
        from 0 in the order links are attached (PX4: the MAVLink instance number)."""
        self.codecs[name] = (codec, len(self.codecs))
        if self.active:
            self._enable(name)

    def _enable(self, name: str) -> None:
        codec, link_id = self.codecs[name]
        if name == self.unsigned_link:
            allow = _allow_everything
        else:
            allow = UNSIGNED_ALLOWED.__contains__
        codec.enable_signing(self.state, link_id, allow, lambda r, mid, s, c: self._rejected(name, r, mid, s, c))

    def _rejected(self, link: str, reason: str, msg_id: int, src_system: int, src_component: int) -> None:
        self.rejected[reason] += 1
        self.rejected_by_link[link] = self.rejected_by_link.get(link, 0) + 1
        self.last_rejected = (reason, msg_id, src_system, src_component, link)

    def set_unix_time(self, unix_s: float) -> None:
        """The host's clock: the signing timestamp is at least this time (MAVLink: max(clock, stored))."""
        self._clock_timestamp = signing_timestamp(unix_s)
        if self.active:
            self.state.timestamp = max(self.state.timestamp, self._clock_timestamp)

    def checkpoint(self) -> None:
        """Persist the timestamp if it moved since the last write."""
        if self.store is not None and self.active and self.state.timestamp > self._saved_timestamp:
            self.store.save(self.state.secret_key, self.state.timestamp)
            self._saved_timestamp = self.state.timestamp

    # -- SETUP_SIGNING -------------------------------------------------------------------------
    def setup_signing(self, msg, link: str, armed: bool, system_id: int, component_id: int, now_us: int) -> list:
        """Apply a SETUP_SIGNING that reached the vehicle (the codec already refused it if it was not signed
        with the current key, except on the unsigned link). Returns nothing to send directly: the outcome
        goes out as a STATUSTEXT on every link with the next poll."""
        if msg.target_system not in (0, system_id) or msg.target_component not in (0, component_id):
            return []
        key = bytes(msg.secret_key)
        blank = key == bytes(KEY_BYTES) and msg.initial_timestamp == 0
        if armed:
            self._say(now_us, M.MAV_SEVERITY_WARNING, "Signing: SETUP_SIGNING refused while armed")
            return []
        if self.active and not getattr(msg, "_signed", False):
            # Only reachable on the unsigned link: key changes there still need the current key.
            self._say(now_us, M.MAV_SEVERITY_WARNING, f"Signing: unsigned SETUP_SIGNING on {link} refused")
            return []
        if blank:
            if not self.active:
                self._say(now_us, M.MAV_SEVERITY_INFO, "Signing: already off")
                return []
            if not self._store(None, 0, now_us):
                return []
            self.state.secret_key = None
            self.state.sign_outgoing = False
            self.state.timestamp = 0
            for codec, _ in self.codecs.values():
                codec.disable_signing()
            self._say(now_us, M.MAV_SEVERITY_INFO, "Signing: disabled, messages no longer signed")
            return []
        timestamp = max(int(msg.initial_timestamp), self.state.timestamp if key == self.state.secret_key else 0)
        timestamp = max(timestamp, self._clock_timestamp)
        if not self._store(key, timestamp, now_us):
            return []
        was = self.active
        self.state.secret_key = key
        self.state.timestamp = timestamp
        for name in self.codecs:
            self._enable(name)
        where = "" if self.store is not None else " (not persisted: no key file)"
        self._say(now_us, M.MAV_SEVERITY_INFO, f"Signing: key {'changed' if was else 'set'}, all links signed{where}")
        return []

    def _store(self, key: bytes | None, timestamp: int, now_us: int) -> bool:
        if self.store is None:
            return True
        try:
            self.store.save(key, timestamp)
        except KeyStoreError as e:
            self._say(now_us, M.MAV_SEVERITY_ERROR, f"Signing: key not changed: {e}")
            return False
        self._saved_timestamp = timestamp
        return True

    # -- reporting -----------------------------------------------------------------------------
    def _say(self, now_us: int, severity: int, text: str) -> None:
        self._texts.append((severity, text))
        if self.on_text is not None:
            self.on_text(now_us, severity, text)

    def poll(self, now_us: int) -> list:
        """Messages for every link: queued STATUSTEXTs, a rejection summary (at most every 10 s while
        rejections go on) and, with a key, NAMED_VALUE_INT SIGN_REJ at 1 Hz."""
        total = self.rejected_total
        if total > self._reported and now_us >= self._next_text_us:
            self._say(now_us, M.MAV_SEVERITY_WARNING, self._summary(total - self._reported))
            self._reported = total
            self._next_text_us = now_us + REJECT_TEXT_PERIOD_US
        if self._texts:  # (imported here: ground imports this module; a poll without texts imports nothing)
            from autopilot.mavlink.ground import statustext

            out = [statustext(sev, text) for sev, text in self._texts]
            self._texts.clear()
        else:
            out = []
        if self.active:
            if now_us >= self._next_counter_us:
                self._next_counter_us = now_us + COUNTER_PERIOD_US
                out.append(M.MAVLink_named_value_int_message(now_us // 1000 & 0xFFFFFFFF, COUNTER_NAME, total))
            if now_us >= self._next_checkpoint_us:
                self._next_checkpoint_us = now_us + CHECKPOINT_PERIOD_US
                try:
                    self.checkpoint()
                except KeyStoreError as e:
                    from autopilot.mavlink.ground import statustext

                    out.append(statustext(M.MAV_SEVERITY_ERROR, f"Signing: {e}"))
        return out

    def _summary(self, new: int) -> str:
        r = self.rejected
        text = (f"Signing: rejected {new} message{'s' if new != 1 else ''} (total {r[REJECT_UNSIGNED]} unsigned, "
                f"{r[REJECT_BAD_SIGNATURE]} bad signature, {r[REJECT_REPLAY]} replayed)")
        if self.last_rejected is not None:
            reason, mid, s, c, link = self.last_rejected
            msgtype = M.mavlink_map.get(mid)
            text += f"; last {msgtype.msgname if msgtype else mid} from {s}/{c} on {link}"
        return text

    def status(self) -> dict:
        return {"active": self.active, "unsigned_link": self.unsigned_link, "timestamp": self.state.timestamp,
                "rejected": dict(self.rejected), "rejected_total": self.rejected_total,
                "rejected_by_link": dict(self.rejected_by_link),
                "key_file": None if self.store is None else str(self.store.path)}


def _allow_everything(msg_id: int) -> bool:
    return True
