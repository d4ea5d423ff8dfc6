"""An independent MAVLink peer for the signing tests: pymavlink's own mavutil and its signing, in a process
of its own (mavutil's dialect is module-wide state). Prints one JSON line with what it saw.

    python pymavlink_peer.py udp PORT [--key HEX] [--provision HEX] [--set NAME VALUE]
        listen on 127.0.0.1:PORT (where the vehicle's GCS link sends), optionally provision HEX with an
        unsigned SETUP_SIGNING first (MAVProxy's `signing setup`), sign with the key (mavutil
        setup_signing, no unsigned message accepted), set a parameter and wait for its PARAM_VALUE
    python pymavlink_peer.py tlog FILE --key HEX
        read a .tlog with the key and pymavlink's signature check (unsigned HEARTBEATs let through, PX4's
        allowlist: other vehicles on a shared port); counts per source system
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import mavlink_dialect  # noqa: E402

mavlink_dialect.register_with_mavutil()
from pymavlink import mavutil  # noqa: E402


def counters(conn) -> dict:
    s = conn.mav.signing
    return {"goodsig": s.goodsig_count, "badsig": s.badsig_count, "reject": s.reject_count,
            "unsigned": s.unsigned_count}


def udp(args) -> dict:
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{args.port}", dialect="aerial_manipulation",
                                      source_system=254, source_component=190)
    conn.mav.robust_parsing = True
    out: dict = {"heartbeat_signed": None, "param_value": None, "param_value_signed": None}
    if args.provision:
        key = bytes.fromhex(args.provision)
        first = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=3)  # learn the vehicle's address
        out["heartbeat_before"] = None if first is None else bool(first.get_header().incompat_flags & 1)
        ts = int((time.time() - 1420070400) * 100_000)
        conn.mav.setup_signing_send(1, 1, list(key), ts)
        conn.setup_signing(key, sign_outgoing=True)
    elif args.key:
        conn.setup_signing(bytes.fromhex(args.key), sign_outgoing=True)
    hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=args.wait)
    if hb is not None:
        out["heartbeat_signed"] = bool(hb._signed)
    if args.set:
        name, value = args.set[0], float(args.set[1])
        if getattr(conn, "last_address", None) is None:  # nothing heard yet: nowhere to send
            conn.recv_match(blocking=True, timeout=args.wait)
        conn.mav.param_set_send(1, 1, name.encode(), value, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        end = time.time() + args.wait
        while time.time() < end:
            m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=max(0.05, end - time.time()))
            if m is not None and m.param_id == name:
                out["param_value"], out["param_value_signed"] = m.param_value, bool(m._signed)
                break
    out.update(counters(conn))
    return out


def tlog(args) -> dict:
    conn = mavutil.mavlink_connection(args.path, dialect="aerial_manipulation", robust_parsing=True)
    conn.setup_signing(bytes.fromhex(args.key), sign_outgoing=False, initial_timestamp=0,
                       allow_unsigned_callback=lambda mav, msg_id: msg_id == 0)
    n, bad, types, by_system = 0, 0, set(), {}
    while True:
        m = conn.recv_match()
        if m is None:
            break
        if m.get_type() == "BAD_DATA":
            bad += 1
            continue
        n += 1
        types.add(m.get_type())
        seen = by_system.setdefault(str(m.get_srcSystem()), {"verified": 0, "unverified": 0})
        seen["verified" if m._signed else "unverified"] += 1
    return {"messages": n, "bad_data": bad, "types": sorted(types), "by_system": by_system, **counters(conn)}


def main() -> None:
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="what", required=True)
    u = sub.add_parser("udp")
    u.add_argument("port", type=int)
    u.add_argument("--key")
    u.add_argument("--provision")
    u.add_argument("--set", nargs=2)
    u.add_argument("--wait", type=float, default=2.0)
    t = sub.add_parser("tlog")
    t.add_argument("path")
    t.add_argument("--key", required=True)
    args = ap.parse_args()
    print(json.dumps(udp(args) if args.what == "udp" else tlog(args)), flush=True)


if __name__ == "__main__":
    main()
