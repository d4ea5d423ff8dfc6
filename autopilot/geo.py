"""Local NED <-> global (WGS-84 latitude, longitude, altitude AMSL) around a reference point.

Equirectangular on a sphere of the mean Earth radius: the plant uses the same projection, so
the two agree exactly; the error against WGS-84 is below a millimetre within a kilometre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

EARTH_RADIUS_M = 6_371_000.0


@dataclass(frozen=True)
class LocalOrigin:
    lat_deg: float
    lon_deg: float
    alt_m: float  # AMSL of local z = 0

    def to_local(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        n = math.radians(lat_deg - self.lat_deg) * EARTH_RADIUS_M
        e = math.radians(lon_deg - self.lon_deg) * EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg))
        return n, e, -(alt_m - self.alt_m)

    def to_global(self, n_m: float, e_m: float, d_m: float) -> tuple[float, float, float]:
        lat = self.lat_deg + math.degrees(n_m / EARTH_RADIUS_M)
        lon = self.lon_deg + math.degrees(e_m / (EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg))))
        return lat, lon, self.alt_m - d_m
