"""Hostile MAVLink input for the fault-tolerance benchmarks: random bytes, damaged frames and valid
frames of any dialect message with random field values (NaN, Inf, extremes, random).

    gen = FrameFuzzer(seed, system_id=245, component_id=190)
    data = gen.frame(msg_ids, target_system=1)   # one MAVLink 2 frame (or junk), bytes

Every field of a generated message gets, with equal odds, an extreme of its type (0, min, max),
a random value of its type or, for floats, NaN / +-Inf / +-3e38 / a small random number; char
arrays get random bytes. `target_system` / `target_component` fields are set by the caller's
addressing choice so a frame can be made for the vehicle or for someone else.
"""

from __future__ import annotations

import math
import random
import struct

from mavlink_dialect import Codec, mavlink as M

_INT_RANGES = {
    "int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767), "uint16_t": (0, 65535),
    "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
    "uint64_t": (0, 2**64 - 1), "uint8_t_mavlink_version": (0, 255),
}
_FLOAT_SPECIALS = (math.nan, math.inf, -math.inf, 3e38, -3e38, 0.0, 1e-45, -1e5, 1e5)


class FrameFuzzer:
    def __init__(self, seed: int, system_id: int = 245, component_id: int = 190):
        self.rng = random.Random(seed)
        self.codec = Codec(system_id, component_id)
        self.kinds = {"junk": 0, "damaged": 0, "valid": 0}

    def value(self, ftype: str, length: int):
        rng = self.rng
        if ftype == "char":
            return bytes(rng.randrange(256) for _ in range(rng.randrange(length + 1)))
        if length:
            return [self.value(ftype, 0) for _ in range(length)]
        if ftype in ("float", "double"):
            r = rng.random()
            if r < 0.5:
                return rng.choice(_FLOAT_SPECIALS)
            return rng.uniform(-1e3, 1e3) if r < 0.8 else rng.uniform(-1e9, 1e9)
        lo, hi = _INT_RANGES[ftype]
        r = rng.random()
        if r < 0.4:
            return rng.choice((lo, hi, 0, 1))
        return rng.randint(lo, hi) if r < 0.7 else rng.randint(max(lo, -10), min(hi, 300))

    def message(self, msg_id: int, target_system: int, target_component: int = 0):
        cls = M.mavlink_map[msg_id]
        lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
        args = {}
        for name, ftype in zip(cls.fieldnames, cls.fieldtypes):
            args[name] = self.value(ftype, lengths.get(name, 0))
        if "target_system" in args:
            args["target_system"] = target_system
        if "target_component" in args:
            args["target_component"] = target_component
        return cls(**args)

    def frame(self, msg_ids, target_system: int, target_component: int = 0) -> bytes:
        """Half valid frames of `msg_ids`, a quarter damaged ones (flipped byte, truncation), a
        quarter random bytes."""
        rng = self.rng
        r = rng.random()
        if r < 0.25:
            self.kinds["junk"] += 1
            return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
        mid = rng.choice(msg_ids)
        try:
            data = self.codec.pack(self.message(mid, target_system, target_component))
        except (struct.error, OverflowError, TypeError, ValueError):
            data = bytes(rng.randrange(256) for _ in range(40))
        if r < 0.5:
            self.kinds["damaged"] += 1
            b = bytearray(data)
            if rng.random() < 0.5 and len(b) > 2:
                b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
            else:
                b = b[: rng.randrange(1, len(b))]
            return bytes(b)
        self.kinds["valid"] += 1
        return data
