"""MAVLink routing between the companion's links, with mavlink-router's rules. Sans-IO.

    r = Router(["fc", "api", "gcs"], local=(sysid, 191))
    for dst in r.route(src, msg):      where a message received on `src` (or made by the local
        ...                            component: src = LOCAL) must go; LOCAL = for the component here

The rules (mavlink-router src/endpoint.cpp `Endpoint::accept_msg`, main branch):
- every endpoint learns the (system, component) pairs of the messages it receives;
- a message is never sent back to an endpoint that has seen its source (no loops);
- an endpoint's outgoing filter drops what it does not allow (here: only common.xml messages to
  the flight controller, the companion's rule for flying a stock PX4);
- target system 0 (or a message without a target): every endpoint;
- a target (system, component): the endpoints that have seen exactly it; a target system with
  component 0: the endpoints that have seen that system;
- anything else is dropped and counted (mavlink-router's "msg_to_unknown").
The local component is one more endpoint that has seen (sysid, 191), so messages for it (or
broadcast) are handed to it and it never receives its own.

Differs from mavlink-router: frames the dialect cannot check (unknown message id) are dropped by
the codec before routing, where mavlink-router forwards them unchecked.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

LOCAL = "local"


@dataclass
class RouteStats:
    routed: int = 0
    filtered: int = 0
    to_unknown: int = 0
    per_endpoint_out: dict[str, int] = field(default_factory=dict)


class Router:
    def __init__(self, endpoints: list[str], local: tuple[int, int],
                 allow_out: dict[str, Callable[[int], bool]] | None = None):
        self.endpoints = [*endpoints, LOCAL]
        self.seen: dict[str, set[tuple[int, int]]] = {e: set() for e in self.endpoints}
        self.seen[LOCAL].add(local)
        self.allow_out = allow_out or {}
        self.stats = RouteStats()
        self.filtered_ids: dict[int, int] = {}

    def learn(self, endpoint: str, msg) -> None:
        self.seen[endpoint].add((msg.get_srcSystem(), msg.get_srcComponent()))

    def has_system(self, endpoint: str, sysid: int) -> bool:
        return any(s == sysid for s, _ in self.seen[endpoint])

    def route(self, src: str, msg) -> list[str]:
        """Endpoints (possibly LOCAL) that must get `msg`, received on `src`."""
        if src != LOCAL:
            self.learn(src, msg)
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        mid = msg.get_msgId()
        out = []
        filtered = False
        for e in self.endpoints:
            if e == src or source in self.seen[e]:
                continue
            allow = self.allow_out.get(e)
            if allow is not None and not allow(mid):
                if ts == 0 or (ts, tc) in self.seen[e] or (tc == 0 and self.has_system(e, ts)):
                    filtered = True
                continue
            if ts == 0:
                out.append(e)
            elif tc > 0 and (ts, tc) in self.seen[e]:
                out.append(e)
            elif tc == 0 and self.has_system(e, ts):
                out.append(e)
        if filtered:
            self.stats.filtered += 1
            self.filtered_ids[mid] = self.filtered_ids.get(mid, 0) + 1
        if out:
            self.stats.routed += 1
            for e in out:
                self.stats.per_endpoint_out[e] = self.stats.per_endpoint_out.get(e, 0) + 1
        elif not filtered:
            self.stats.to_unknown += 1
        return out
