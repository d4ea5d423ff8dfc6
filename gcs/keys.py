"""Ground-side MAVLink 2 signing key files: what `amv-gcs --key-file` (AMV_GCS_KEY_FILE) points to.

A key file holds the 32-byte secret as 64 hexadecimal digits and a newline; `amv-gcs signing setup`
and `amv-sitl --signing` create it (random, mode 0600, folder 0700) when it does not exist. Also read:
a raw 32-byte file, and PX4's 40-byte key record (``mavlink-signing-key.bin``: key, then the timestamp),
so a vehicle's own key file works as a ground key. A key file readable by other users is refused (as
ssh refuses such private keys). Keys are never printed; ``key_id`` is a short fingerprint (first 8 hex
digits of the SHA-256 of the key) to tell two keys apart.
"""

from __future__ import annotations

import hashlib
import os
import secrets
from pathlib import Path

from autopilot.mavlink.signing import KEY_BYTES, RECORD_BYTES, KeyStoreError, readable_by_others, write_private


class KeyFileError(ValueError):
    """A key file that cannot be used: one line for the user."""


def load_key(path: str | Path) -> bytes:
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise KeyFileError(f"key file {path} does not exist (`amv-gcs --key-file {path} signing setup` creates "
                           "one and installs it on the vehicle)") from None
    except IsADirectoryError:
        raise KeyFileError(f"key file {path}: is a directory") from None
    except OSError as e:
        raise KeyFileError(f"cannot read key file {path}: {e.strerror or e}") from None
    if readable_by_others(path):
        mode = os.stat(path).st_mode & 0o777
        raise KeyFileError(f"key file {path} is readable by other users (mode {mode:04o}): chmod 600 {path}")
    if len(data) in (KEY_BYTES, RECORD_BYTES):  # raw bytes (64 hex digits are longer)
        key = data[:KEY_BYTES]
    else:
        text = data.strip()
        try:
            key = bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            key = b""
        if len(key) != KEY_BYTES:
            raise KeyFileError(f"key file {path}: not a signing key (64 hex digits, or 32 raw bytes, or PX4's "
                               "40-byte key record)")
    if key == bytes(KEY_BYTES):
        raise KeyFileError(f"key file {path}: the all-zero key means 'no key' in MAVLink; use another one")
    return key


def create_key(path: str | Path) -> bytes:
    """A new random key written to ``path`` (which must not exist), mode 0600."""
    path = Path(path)
    if path.exists():
        raise KeyFileError(f"key file {path} exists already")
    key = secrets.token_bytes(KEY_BYTES)
    try:
        write_private(path, key.hex().encode() + b"\n")
    except KeyStoreError as e:
        raise KeyFileError(str(e)) from None
    return key


def load_or_create(path: str | Path) -> tuple[bytes, bool]:
    """(key, created): the key of ``path``, or a new one written there if the file does not exist."""
    path = Path(path)
    if not path.exists():
        return create_key(path), True
    return load_key(path), False


def key_id(key: bytes) -> str:
    return hashlib.sha256(key).hexdigest()[:8]
