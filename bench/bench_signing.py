"""Benchmark: what MAVLink 2 signing costs on a ground link, against the same link unsigned, in one run.

Per frame (the vehicle's telemetry mix of one second on both ground links): pack on the vehicle and
parse on the ground station, unsigned (no key: the path every existing run takes) and signed (pymavlink
signs, the receiver checks signature and stream); and the vehicle's cost of refusing a flood of
unsigned and of wrongly signed frames. Prints microseconds per frame and the ratios to unsigned.

    python bench/bench_signing.py [--frames N] [--repeat R]
"""

from __future__ import annotations

import argparse
import statistics
import time

from mavlink_dialect import Codec, mavlink as M

from autopilot.params import ParamStore
from autopilot.vehicle import Vehicle

KEY = bytes(range(1, 33))
OTHER = bytes(range(40, 72))


def telemetry_mix() -> list:
    """One second of the vehicle's streams (both links, no estimate yet: what builds without a plant)
    plus the frames the tests use, so the mix has small and large messages."""
    v = Vehicle(ParamStore("tuned"), "estimated")
    msgs = []
    for mid in v.ground.telemetry.builders:
        m = v.ground.telemetry.build(mid, 1_000_000)
        if m is not None:
            msgs.append(m)
    msgs += [M.MAVLink_attitude_message(1000, 0.01, -0.02, 0.5, 0.0, 0.0, 0.0),
             M.MAVLink_local_position_ned_message(1000, 0.1, -0.2, -2.0, 0.0, 0.0, 0.0),
             M.MAVLink_statustext_message(6, b"Takeoff complete"),
             M.MAVLink_param_value_message(b"ATT_RP_P", 5.0, 9, 120, 3)]
    return msgs


def signing(codec: Codec, key: bytes, link_id: int) -> Codec:
    st = M.MAVLinkSigning()
    st.secret_key, st.timestamp = key, 1
    codec.enable_signing(st, link_id)
    return codec


def per_frame_us(fn, n: int) -> float:
    t = time.perf_counter()
    fn()
    return (time.perf_counter() - t) / n * 1e6


def run_once(msgs: list, n: int) -> dict[str, float]:
    seq = [msgs[i % len(msgs)] for i in range(n)]
    out: dict[str, float] = {}
    for name, key in (("unsigned", None), ("signed", KEY)):
        tx, rx = Codec(1, 1), Codec(255, 190)
        if key is not None:
            signing(tx, key, 0)
            signing(rx, key, 1)
        frames: list[bytes] = []
        out[f"pack {name}"] = per_frame_us(lambda: frames.extend(tx.pack(m) for m in seq), n)
        out[f"parse {name}"] = per_frame_us(lambda: [rx.parse(f, final=True) for f in frames], n)
        assert rx.packets_received == n, (name, rx.stats())
    cmd = M.MAVLink_command_long_message(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)
    for name, attacker in (("unsigned", Codec(200, 1)), ("wrong key", signing(Codec(200, 1), OTHER, 0))):
        rx = signing(Codec(1, 1), KEY, 0)
        flood = [attacker.pack(cmd) for _ in range(n)]
        out[f"refuse {name}"] = per_frame_us(lambda: [rx.parse(f, final=True) for f in flood], n)
        assert sum(rx.rejected.values()) == n
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    msgs = telemetry_mix()
    runs = [run_once(msgs, args.frames) for _ in range(args.repeat)]
    med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    print(f"{len(msgs)} message types, {args.frames} frames x {args.repeat} runs (median), us per frame:")
    for k, v in med.items():
        base = med.get(k.replace("signed", "unsigned")) if k.endswith(" signed") else None
        ratio = f"  ({v / base:.2f}x unsigned)" if base else ""
        print(f"  {k:18s} {v:7.2f}{ratio}")
    print(f"  a vehicle refuses about {1e6 / med['refuse unsigned']:.0f} unsigned or "
          f"{1e6 / med['refuse wrong key']:.0f} wrongly signed frames per second of CPU")


if __name__ == "__main__":
    main()
