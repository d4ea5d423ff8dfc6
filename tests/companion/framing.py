"""Helpers for the companion's sans-IO tests: messages with real MAVLink headers."""

from __future__ import annotations

from mavlink_dialect import Codec


def framed(msg, sysid: int, compid: int):
    """`msg` as received from (sysid, compid): packed and parsed again, header and all."""
    c = Codec(sysid, compid)
    return c.parse(c.pack(msg), final=True)[0]
