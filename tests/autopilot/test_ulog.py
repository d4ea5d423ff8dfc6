"""The onboard ULog: pyulog (PX4's own parser) reads what ULogWriter writes, field for field."""

from __future__ import annotations

import pytest

pyulog = pytest.importorskip("pyulog")

from autopilot.params import PARAM_DEFS, ParamStore  # noqa: E402
from autopilot.ulog import TOPICS, ULogWriter  # noqa: E402


def test_pyulog_reads_topics_info_and_parameters(tmp_path):
    store = ParamStore("tuned")
    params = [(d.name, d.type, store[d.name]) for d in PARAM_DEFS]
    w = ULogWriter(tmp_path / "f.ulg", 1_000_000, {"sys_name": "AMV", "ver_sw": "amv-0.1.0"}, params)
    for k in range(10):
        t = 1_000_000 + k * 20_000
        w.log("vehicle_local_position", t, 0.1 * k, -0.2 * k, -2.0, 0.0, 0.0, 0.0)
        w.log("vehicle_attitude", t, 1.0, 0.0, 0.0, 0.0)
        w.log("vehicle_status", t, 4, 2)
    w.close()
    log = pyulog.ULog(str(tmp_path / "f.ulg"))
    assert log.msg_info_dict["sys_name"] == "AMV" and log.msg_info_dict["ver_sw"] == "amv-0.1.0"
    assert log.initial_parameters["ATT_RP_P"] == pytest.approx(store["ATT_RP_P"])
    assert log.initial_parameters["EST_AID"] == store["EST_AID"]
    assert len(log.initial_parameters) == len(PARAM_DEFS)
    pos = log.get_dataset("vehicle_local_position").data
    assert list(pos["timestamp"]) == [1_000_000 + k * 20_000 for k in range(10)]
    assert pos["x"][9] == pytest.approx(0.9) and pos["y"][9] == pytest.approx(-1.8) and pos["z"][0] == -2.0
    att = log.get_dataset("vehicle_attitude").data
    assert att["q[0]"][0] == 1.0
    assert log.get_dataset("vehicle_status").data["arming_state"][0] == 2


def test_every_topic_starts_with_a_timestamp():
    for name, fields in TOPICS.items():
        assert fields[0] == ("uint64_t", "timestamp"), name
