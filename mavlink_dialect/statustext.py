"""STATUSTEXT as a receiver reads it: MAVLink 2 splits a long text into chunks of 50 bytes that share
a non-zero ``id``, the last one shorter (or the 255th); ``id`` 0 is a text of its own."""

from __future__ import annotations

TEXT_LEN = 50  # bytes of STATUSTEXT.text
MAX_CHUNKS = 255  # chunk_seq is a uint8


def text_field(field) -> str:
    """A char[] field as a str, cut at its first NUL (pymavlink gives str or bytes by version)."""
    if isinstance(field, (bytes, bytearray)):
        field = bytes(field).split(b"\0", 1)[0].decode("ascii", "replace")
    return field.split("\0", 1)[0]


class StatustextJoiner:
    """Feed every STATUSTEXT of one sender; each call returns the whole text once its last chunk came."""

    def __init__(self) -> None:
        self._parts: dict[int, list[str]] = {}  # id -> chunks so far

    def feed(self, msg) -> str | None:
        raw = text_field(msg.text)
        text_id = getattr(msg, "id", 0)
        if not text_id:
            return raw
        parts = self._parts.setdefault(text_id, [])
        parts.append(raw)
        if len(raw.encode()) >= TEXT_LEN and len(parts) < MAX_CHUNKS:
            return None
        del self._parts[text_id]
        return "".join(parts)
