"""Geofence as PX4's navigator runs it (src/modules/navigator/geofence.cpp).

The fence is the union of
- GF_MAX_HOR_DIST: horizontal distance from home (0 = off, PX4's default),
- GF_MAX_VER_DIST: height above home (0 = off, PX4's default),
- the fence mission (MISSION_TYPE_FENCE: polygons from NAV_FENCE_POLYGON_VERTEX_INCLUSION /
  _EXCLUSION vertices, circles from NAV_FENCE_CIRCLE_INCLUSION / _EXCLUSION): a position is
  inside when it is in at least one inclusion area (if there is any) and in no exclusion area,
  exactly PX4's rule; a return point (NAV_FENCE_RETURN_POINT) is stored and ignored.

`violation(pos)` says why a position is outside (None: inside); the same rule validates mission
items, reposition and offboard position setpoints, end-effector targets, and is checked against
the vehicle's actual position in every mode (including offboard attitude) by the commander, which
then takes GF_ACTION (0 none, 1 warning, 2 hold, 3 return, 4 terminate, 5 land). With GF_PREDICT
the check uses the point where a hold started now would bring the vehicle to rest (the body
reference braking within `Commander.hold_limits` from its velocity and the acceleration under
way, plus one commander period: `Commander.braking_point`), so the hold starts while the vehicle can
still stop at the fence (PX4's "pre-emptive" triggering). A bare v^2 / (2 MPC_ACC_HOR) ignores the
acceleration under way and the time the jerk limit needs to reverse it: POSCTL builds acceleration
at MPC_JERK_MAX, the hold brakes at MPC_JERK_AUTO, and a stick push stopped metres past the fence.
"""

from __future__ import annotations

import math
from typing import Callable

from mavlink_dialect import mavlink as M

from autopilot.geo import LocalOrigin

POLY_IN, POLY_OUT = M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
CIRCLE_IN, CIRCLE_OUT = M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
RETURN_POINT = M.MAV_CMD_NAV_FENCE_RETURN_POINT
FENCE_COMMANDS = (POLY_IN, POLY_OUT, CIRCLE_IN, CIRCLE_OUT, RETURN_POINT)


def _inside_polygon(x: float, y: float, pts: list[tuple[float, float]]) -> bool:
    inside = False
    j = len(pts) - 1
    for i in range(len(pts)):
        xi, yi = pts[i]
        xj, yj = pts[j]
        if (yi > y) != (yj > y) and x < (xj - xi) * (y - yi) / (yj - yi) + xi:
            inside = not inside
        j = i
    return inside


def fence_areas(items: list) -> tuple[list, str]:
    """The fence mission's items as areas [(inclusion, "polygon", [(lat, lon), ...]) |
    (inclusion, "circle", (lat, lon, radius_m))], and a problem ("" if none)."""
    areas, k = [], 0
    while k < len(items):
        it = items[k]
        if it.command in (POLY_IN, POLY_OUT):
            n = int(it.param1) if math.isfinite(it.param1) else 0
            group = items[k:k + n]
            if n < 3 or len(group) < n or any(g.command != it.command for g in group):
                return [], f"item {it.seq}: polygon needs {max(n, 3)} vertices of the same kind"
            areas.append((it.command == POLY_IN, "polygon", [(g.x * 1e-7, g.y * 1e-7) for g in group]))
            k += n
            continue
        if it.command in (CIRCLE_IN, CIRCLE_OUT):
            if not (math.isfinite(it.param1) and it.param1 >= 0):
                return [], f"item {it.seq}: circle radius must be >= 0"
            areas.append((it.command == CIRCLE_IN, "circle", (it.x * 1e-7, it.y * 1e-7, it.param1)))
        elif it.command != RETURN_POINT:
            return [], f"item {it.seq}: command {it.command} is not a fence item"
        k += 1
    return areas, ""


class Geofence:
    def __init__(self, params, items: Callable[[], list] = lambda: []):
        self.params = params
        self._items = items
        self._key = None
        self._areas: list = []

    def _fence(self) -> list:
        items = self._items()
        key = tuple(getattr(it, "key", lambda: it)() for it in items)
        if key != self._key:
            self._key = key
            self._areas, _ = fence_areas(items)
        return self._areas

    def violation(self, pos_ned_m, home_ned_m, origin: LocalOrigin | None) -> str | None:
        """Why `pos_ned_m` is outside the fence (None: inside)."""
        if not all(math.isfinite(v) for v in pos_ned_m):
            return "not a finite position"
        home = home_ned_m or (0.0, 0.0, 0.0)
        hmax, vmax = self.params["GF_MAX_HOR_DIST"], self.params["GF_MAX_VER_DIST"]
        if hmax > 0 and math.hypot(pos_ned_m[0] - home[0], pos_ned_m[1] - home[1]) > hmax:
            return f"more than GF_MAX_HOR_DIST {hmax:g} m from home"
        if vmax > 0 and home[2] - pos_ned_m[2] > vmax:
            return f"higher than GF_MAX_VER_DIST {vmax:g} m above home"
        areas = self._fence()
        if not areas or origin is None:
            return None
        lat, lon, _ = origin.to_global(*pos_ned_m)
        had_inclusion = inside_inclusion = False
        for inclusion, kind, shape in areas:
            if kind == "polygon":
                inside = _inside_polygon(lat, lon, shape)
            else:
                n, e, _ = origin.to_local(shape[0], shape[1], 0.0)
                inside = math.hypot(pos_ned_m[0] - n, pos_ned_m[1] - e) <= shape[2]
            if inclusion:
                had_inclusion = True
                inside_inclusion |= inside
            elif inside:
                return "inside an exclusion fence"
        if had_inclusion and not inside_inclusion:
            return "outside the inclusion fence"
        return None
