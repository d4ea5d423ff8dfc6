"""gcs.plan: QGroundControl .plan read/write, MISSION_ITEM_INT conversion, and missions/paper_reach.plan."""

from __future__ import annotations

import copy
import json
import math
import sys
from pathlib import Path

import pytest

from gcs.plan import Plan, PlanError, PlanItem, from_mission_items, parse_plan, read_plan, to_mission_items, write_plan

REPO = Path(__file__).resolve().parents[2]
PAPER_PLAN = REPO / "missions" / "paper_reach.plan"
NAN = math.nan


def test_paper_plan_content():
    doc = json.loads(PAPER_PLAN.read_text())
    assert doc["fileType"] == "Plan" and doc["version"] == 1
    assert {"mission", "geoFence", "rallyPoints", "groundStation"} <= set(doc)  # what QGC's loader expects
    m = doc["mission"]
    assert m["version"] == 2 and m["firmwareType"] == 12 and len(m["plannedHomePosition"]) == 3
    takeoff, ee, land = m["items"]
    for it in (takeoff, ee, land):
        assert it["type"] == "SimpleItem" and it["autoContinue"] is True and len(it["params"]) == 7
    assert (takeoff["command"], takeoff["frame"], takeoff["params"][6]) == (22, 3, 2)
    assert takeoff["params"][:4] == [None] * 4
    assert (ee["command"], ee["frame"]) == (45080, 1)
    assert ee["params"] == [15, 0.002, 0, 0, 0.77587, -0.5, -1.3816]
    assert (land["command"], land["frame"]) == (21, 3)


def test_plan_round_trips_through_the_file(tmp_path):
    plan = read_plan(PAPER_PLAN)
    assert math.isnan(plan.items[0].params[0])  # null -> NaN
    out = write_plan(tmp_path / "again.plan", plan)
    assert out.read_text() == PAPER_PLAN.read_text()  # byte-identical
    again = read_plan(out)
    assert [i.key() for i in again.items] == [i.key() for i in plan.items]
    assert again.planned_home == plan.planned_home


def paper_script_items():
    pytest.importorskip("mavsdk")
    sys.path.insert(0, str(REPO / "missions"))
    try:
        import paper_reach
    finally:
        sys.path.remove(str(REPO / "missions"))
    return paper_reach.mission_items(15.0, 0.002)


def _fields(it) -> tuple:
    def f(v):
        return "nan" if isinstance(v, float) and math.isnan(v) else v
    return tuple(f(getattr(it, k)) for k in ("seq", "frame", "command", "current", "autocontinue", "param1",
                                             "param2", "param3", "param4", "x", "y", "z", "mission_type"))


def test_plan_converts_to_the_items_of_the_paper_reach_script():
    ours = to_mission_items(read_plan(PAPER_PLAN))
    theirs = paper_script_items()
    # The script uses frame 6 (GLOBAL_RELATIVE_ALT_INT), the plan frame 3 (GLOBAL_RELATIVE_ALT, as QGC
    # writes it): the same altitude reference; MAVLink deprecated the _INT frame aliases.
    norm = [tuple(3 if (k == 1 and v == 6) else v for k, v in enumerate(_fields(t))) for t in theirs]
    assert [_fields(o) for o in ours] == norm
    assert [t.frame for t in theirs] == [6, 1, 6] and [o.frame for o in ours] == [3, 1, 3]
    ee = ours[1]
    assert (ee.x, ee.y, ee.z) == (7759, -5000, -1.3816)  # local NED: metres * 1e4


def test_mission_items_convert_back():
    plan = read_plan(PAPER_PLAN)
    back = from_mission_items(to_mission_items(plan), plan.planned_home)
    for a, b in zip(plan.items, back.items):
        assert (a.command, a.frame, a.auto_continue) == (b.command, b.frame, b.auto_continue)
        for pa, pb in zip(a.params, b.params):
            assert (math.isnan(pa) and math.isnan(pb)) or pa == pytest.approx(pb, abs=0.5e-4)


def test_global_and_mission_frame_scaling():
    plan = Plan(items=[PlanItem(16, 3, [0, 1, 0, NAN, 47.397742, 8.545594, 10.0]),
                       PlanItem(178, 2, [1, 2.5, -1, 0, NAN, 3.0, NAN]),
                       PlanItem(16, 0, [0, 0, 0, 0, -33.8688197, 151.2092955, 500.0])])
    a, b, c = to_mission_items(plan)
    assert (a.x, a.y, a.current) == (473977420, 85455940, 1)
    assert (b.x, b.y, b.current) == (0, 3, 0) and math.isnan(b.z)  # NaN in x -> 0; z stays NaN
    assert (c.x, c.y) == (-338688197, 1512092955)
    back = from_mission_items([a, b, c])
    assert back.items[0].params[4:6] == [pytest.approx(47.397742, abs=1e-9), pytest.approx(8.545594, abs=1e-9)]


def test_nan_is_written_as_null(tmp_path):
    p = write_plan(tmp_path / "n.plan", Plan(items=[PlanItem(20, 2, [NAN] * 7)]))
    assert json.loads(p.read_text())["mission"]["items"][0]["params"] == [None] * 7


def _doc():
    return json.loads(PAPER_PLAN.read_text())


def _broken(edit):
    d = copy.deepcopy(_doc())
    edit(d)
    return d


@pytest.mark.parametrize("edit,message", [
    (lambda d: d.update(fileType="Mission"), 'fileType is "Mission", expected "Plan"'),
    (lambda d: d.pop("mission"), 'no "mission" object'),
    (lambda d: d["mission"].update(version=1), "mission version 1 not supported"),
    (lambda d: d["mission"]["items"][1].update(type="ComplexItem", complexItemType="survey"),
     "item 2: ComplexItem (survey) not supported"),
    (lambda d: d["mission"]["items"][0]["params"].pop(), "item 1: params must be a list of exactly 7"),
    (lambda d: d["mission"]["items"][2].pop("autoContinue"), 'item 3: missing "autoContinue"'),
    (lambda d: d["mission"]["items"][1]["params"].__setitem__(4, "x"), 'item 2: params[4]: expected a number'),
    (lambda d: d["mission"]["items"][0].update(command=70000), "item 1: command 70000 out of range"),
    (lambda d: d["mission"]["items"][0].update(frame=99), "item 1: frame 99 is not a MAV_FRAME"),
])
def test_bad_plans_are_one_clear_error(edit, message):
    with pytest.raises(PlanError) as e:
        parse_plan(_broken(edit), "x.plan")
    assert message in str(e.value) and "\n" not in str(e.value)


def test_unreadable_files(tmp_path):
    (tmp_path / "bad.plan").write_text("{ not json")
    with pytest.raises(PlanError, match=r"bad.plan: not valid JSON \(line 1"):
        read_plan(tmp_path / "bad.plan")
    with pytest.raises(PlanError, match="cannot read"):
        read_plan(tmp_path / "missing.plan")
    with pytest.raises(PlanError, match="does not fit MISSION_ITEM_INT"):
        to_mission_items([PlanItem(45080, 1, [0, 0, 0, 0, 1e6, 0, -1])])  # 1e6 m * 1e4 > int32
