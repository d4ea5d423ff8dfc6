"""QGroundControl .plan files: read, write, and convert to and from MISSION_ITEM_INT.

The format (QGC dev guide "Plan File Format", `MissionController` / `SimpleMissionItem`): a JSON object
with ``fileType: "Plan"``, ``version: 1``, ``groundStation``, ``mission``, ``geoFence`` and
``rallyPoints``. ``mission`` has ``version: 2``, ``firmwareType`` (MAV_AUTOPILOT, 12 = PX4),
``vehicleType`` (MAV_TYPE, 2 = quadrotor), ``cruiseSpeed``, ``hoverSpeed``, ``plannedHomePosition``
``[lat, lon, alt AMSL]`` and ``items``. Only ``SimpleItem`` items are supported (a ``ComplexItem`` such as
a survey expands to many items inside QGC and is refused here): ``command`` (any MAV_CMD number),
``frame`` (MAV_FRAME), ``autoContinue`` and exactly seven ``params`` (p1-p4, then latitude/x,
longitude/y, altitude/z); ``null`` means NaN ("unchanged / default"), and NaN is written as ``null``.
Fences and rally points are kept in the file as read but not uploaded.

To MISSION_ITEM_INT (`to_mission_items`): params 5 and 6 travel as int32 ``x``/``y``: degrees * 1e7 in
global frames (0, 3, 5, 6, 10, 11), metres * 1e4 in local frames (e.g. 1, MAV_FRAME_LOCAL_NED), the
rounded value in MAV_FRAME_MISSION (2); a NaN there becomes 0. ``z`` is param 7 as it is. The first
item is ``current = 1``. `from_mission_items` divides back, so a local x keeps 0.1 mm and a latitude
1e-7 degree.

The end-effector waypoint MAV_CMD_NAV_END_EFFECTOR_WAYPOINT (45080, this project's dialect) is an
ordinary SimpleItem to QGC: stock QGroundControl has no metadata for it, keeps its numbers unchanged
on load and save, and shows it in the plan editor as "Unknown: 45080" (no parameter labels, no map
position since it is in the local frame).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from gcs.protocol import MISSION_FRAME, MissionItem, xy_scale

_INT32 = (-(2**31), 2**31 - 1)
VALID_FRAMES = frozenset(range(0, 22))  # MAV_FRAME 0..21


class PlanError(ValueError):
    """A .plan file that cannot be read or a mission that cannot be converted: one line."""


@dataclass
class PlanItem:
    command: int
    frame: int
    params: list[float]  # 7, NaN for null
    auto_continue: bool = True
    extra: dict = field(default_factory=dict)  # other keys of the item (doJumpId, Altitude, ...), kept

    def key(self) -> tuple:
        return (self.command, self.frame, tuple("nan" if p != p else p for p in self.params), self.auto_continue)


@dataclass
class Plan:
    items: list[PlanItem] = field(default_factory=list)
    planned_home: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    firmware_type: int = 12  # MAV_AUTOPILOT_PX4
    vehicle_type: int = 2  # MAV_TYPE_QUADROTOR
    cruise_speed: float = 5.0
    hover_speed: float = 5.0
    ground_station: str = "amv-gcs"
    geofence: dict = field(default_factory=lambda: {"circles": [], "polygons": [], "version": 2})
    rally_points: dict = field(default_factory=lambda: {"points": [], "version": 2})


def _num(v, where: str, allow_null: bool = True) -> float:
    if v is None and allow_null:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise PlanError(f"{where}: expected a number{' or null' if allow_null else ''}, got {json.dumps(v)}")
    return float(v)


def _int(v, where: str) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or float(v) != int(v):
        raise PlanError(f"{where}: expected an integer, got {json.dumps(v)}")
    return int(v)


def parse_plan(doc, source: str = "plan") -> Plan:
    if not isinstance(doc, dict):
        raise PlanError(f"{source}: not a QGroundControl plan (expected a JSON object)")
    if doc.get("fileType") != "Plan":
        raise PlanError(f"{source}: not a QGroundControl plan (fileType is {json.dumps(doc.get('fileType'))}, "
                        "expected \"Plan\")")
    mission = doc.get("mission")
    if not isinstance(mission, dict):
        raise PlanError(f"{source}: no \"mission\" object")
    if mission.get("version") != 2:
        raise PlanError(f"{source}: mission version {json.dumps(mission.get('version'))} not supported (expected 2)")
    items = mission.get("items")
    if not isinstance(items, list):
        raise PlanError(f"{source}: mission has no \"items\" list")
    plan = Plan()
    home = mission.get("plannedHomePosition")
    if home is not None:
        if not isinstance(home, list) or len(home) != 3:
            raise PlanError(f"{source}: plannedHomePosition must be [lat, lon, alt]")
        plan.planned_home = [_num(v, f"{source}: plannedHomePosition", allow_null=False) for v in home]
    for key, attr in (("firmwareType", "firmware_type"), ("vehicleType", "vehicle_type")):
        if key in mission:
            setattr(plan, attr, _int(mission[key], f"{source}: mission.{key}"))
    for key, attr in (("cruiseSpeed", "cruise_speed"), ("hoverSpeed", "hover_speed")):
        if key in mission:
            setattr(plan, attr, _num(mission[key], f"{source}: mission.{key}", allow_null=False))
    if isinstance(doc.get("groundStation"), str):
        plan.ground_station = doc["groundStation"]
    if isinstance(doc.get("geoFence"), dict):
        plan.geofence = doc["geoFence"]
    if isinstance(doc.get("rallyPoints"), dict):
        plan.rally_points = doc["rallyPoints"]
    for i, it in enumerate(items):
        where = f"{source}: item {i + 1}"
        if not isinstance(it, dict):
            raise PlanError(f"{where}: not an object")
        kind = it.get("type")
        if kind == "ComplexItem":
            raise PlanError(f"{where}: ComplexItem ({it.get('complexItemType', '?')}) not supported; "
                            "only SimpleItem")
        if kind != "SimpleItem":
            raise PlanError(f"{where}: type {json.dumps(kind)}, expected \"SimpleItem\"")
        for key in ("command", "frame", "params", "autoContinue"):
            if key not in it:
                raise PlanError(f"{where}: missing \"{key}\"")
        command = _int(it["command"], f"{where}: command")
        if not 0 <= command <= 65535:
            raise PlanError(f"{where}: command {command} out of range 0..65535")
        frame = _int(it["frame"], f"{where}: frame")
        if frame not in VALID_FRAMES:
            raise PlanError(f"{where}: frame {frame} is not a MAV_FRAME")
        params = it["params"]
        if not isinstance(params, list) or len(params) != 7:
            raise PlanError(f"{where}: params must be a list of exactly 7 numbers or nulls")
        values = [_num(v, f"{where}: params[{k}]") for k, v in enumerate(params)]
        if not isinstance(it["autoContinue"], bool):
            raise PlanError(f"{where}: autoContinue must be true or false")
        extra = {k: v for k, v in it.items() if k not in ("type", "command", "frame", "params", "autoContinue")}
        plan.items.append(PlanItem(command, frame, values, it["autoContinue"], extra))
    return plan


def read_plan(path: str | Path) -> Plan:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except IsADirectoryError:
        raise PlanError(f"{path}: is a directory, not a .plan file") from None
    except OSError as e:
        raise PlanError(f"cannot read {path}: {e.strerror or e}") from None
    except UnicodeDecodeError:
        raise PlanError(f"{path}: not a QGroundControl plan (not UTF-8 text)") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise PlanError(f"{path}: not valid JSON (line {e.lineno}, column {e.colno}: {e.msg})") from None
    return parse_plan(doc, str(path))


def _json_num(v: float):
    if v != v:
        return None
    if math.isinf(v):
        raise PlanError("infinite parameter cannot be written to a .plan")
    return int(v) if float(v).is_integer() and abs(v) < 2**53 else v


def plan_to_json(plan: Plan) -> dict:
    items = []
    for i, it in enumerate(plan.items):
        d = {"autoContinue": bool(it.auto_continue), "command": it.command}
        d.update({k: v for k, v in it.extra.items()})
        d.setdefault("doJumpId", i + 1)
        d.update({"frame": it.frame, "params": [_json_num(p) for p in it.params], "type": "SimpleItem"})
        items.append(dict(sorted(d.items())))
    return {
        "fileType": "Plan",
        "geoFence": plan.geofence,
        "groundStation": plan.ground_station,
        "mission": {
            "cruiseSpeed": _json_num(plan.cruise_speed),
            "firmwareType": plan.firmware_type,
            "hoverSpeed": _json_num(plan.hover_speed),
            "items": items,
            "plannedHomePosition": [_json_num(v) for v in plan.planned_home],
            "vehicleType": plan.vehicle_type,
            "version": 2,
        },
        "rallyPoints": plan.rally_points,
        "version": 1,
    }


def write_plan(path: str | Path, plan: Plan) -> Path:
    path = Path(path)
    text = json.dumps(plan_to_json(plan), indent=4, allow_nan=False) + "\n"
    try:
        path.write_text(text, encoding="utf-8")
    except OSError as e:
        raise PlanError(f"cannot write {path}: {e.strerror or e}") from None
    return path


# -- MISSION_ITEM_INT --------------------------------------------------------------------------------

def _xy(value: float, frame: int, where: str) -> int:
    if value != value:
        return 0
    scaled = value * xy_scale(frame)
    if not math.isfinite(scaled) or not _INT32[0] <= round(scaled) <= _INT32[1]:
        raise PlanError(f"{where}: {value!r} does not fit MISSION_ITEM_INT (int32 after scaling by "
                        f"{xy_scale(frame):g})")
    return int(round(scaled))


def to_mission_items(plan: Plan | list[PlanItem], mission_type: int = 0) -> list[MissionItem]:
    items = plan.items if isinstance(plan, Plan) else plan
    out = []
    for i, it in enumerate(items):
        where = f"item {i + 1}"
        p = [float(v) for v in it.params]
        for k in (0, 1, 2, 3, 6):
            if math.isinf(p[k]):
                raise PlanError(f"{where}: param{k + 1} is infinite")
        out.append(MissionItem(i, it.frame, it.command, 1 if i == 0 else 0, int(bool(it.auto_continue)),
                               p[0], p[1], p[2], p[3], _xy(p[4], it.frame, where), _xy(p[5], it.frame, where),
                               p[6], mission_type))
    return out


def from_mission_items(items: list[MissionItem], planned_home=None) -> Plan:
    plan = Plan()
    if planned_home is not None:
        plan.planned_home = [float(v) for v in planned_home]
    for it in items:
        s = xy_scale(it.frame)
        x = float(it.x) if it.frame == MISSION_FRAME else it.x / s
        y = float(it.y) if it.frame == MISSION_FRAME else it.y / s
        plan.items.append(PlanItem(it.command, it.frame, [it.param1, it.param2, it.param3, it.param4, x, y, it.z],
                                   bool(it.autocontinue)))
    return plan
