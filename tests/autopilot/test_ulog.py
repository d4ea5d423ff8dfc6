"""The onboard ULog file: pyulog (PX4's own parser) reads what ULogWriter writes, field for field,
with info, parameters and logged messages (tests/autopilot/ground/test_ground_ulog.py: in flight)."""

from __future__ import annotations

import pytest

pyulog = pytest.importorskip("pyulog")

from autopilot.params import PARAM_DEFS, ParamStore  # noqa: E402
from autopilot.ulog import TOPICS, ULogWriter  # noqa: E402


def test_pyulog_reads_topics_info_parameters_and_messages(tmp_path):
    store = ParamStore("tuned")
    params = [(d.name, d.type, store[d.name]) for d in PARAM_DEFS]
    w = ULogWriter(tmp_path / "f.ulg", 1_000_000, {"sys_name": "AMV", "ver_hw": "SITL_X", "ver_sw_release": 0x010F00FF},
                   params)
    for k in range(10):
        t = 1_000_000 + k * 20_000
        w.log("arm_joint_state", t, 0.1 * k, -0.2 * k, 0.0, 0.0, 0.5, -0.5)
        w.log("actuator_outputs", t, 6, *([0.25] * 16))
    w.log_message(1_100_000, 4, "Preflight Fail: no motion capture")
    w.log_message(1_150_000, 6, "Armed by external command")
    w.close()
    log = pyulog.ULog(str(tmp_path / "f.ulg"))
    assert log.msg_info_dict["sys_name"] == "AMV" and log.msg_info_dict["ver_hw"] == "SITL_X"
    assert log.msg_info_dict["ver_sw_release"] == 0x010F00FF
    assert log.initial_parameters["ATT_RP_P"] == pytest.approx(store["ATT_RP_P"])
    assert log.initial_parameters["SYS_FAILURE_EN"] == 0
    assert len(log.initial_parameters) == len(PARAM_DEFS)
    js = log.get_dataset("arm_joint_state").data
    assert list(js["timestamp"]) == [1_000_000 + k * 20_000 for k in range(10)]
    assert js["position[0]"][9] == pytest.approx(0.9) and js["position[1]"][9] == pytest.approx(-1.8)
    assert log.get_dataset("actuator_outputs").data["noutputs"][0] == 6
    # PX4 writes the level as the ASCII digit of the syslog level: '4' warning, '6' info
    msgs = [(m.timestamp, m.log_level, m.message) for m in log.logged_messages]
    assert msgs == [(1_100_000, ord("4"), "Preflight Fail: no motion capture"),
                    (1_150_000, ord("6"), "Armed by external command")]


def test_every_topic_starts_with_a_timestamp():
    for name, fields in TOPICS.items():
        assert fields[0] == ("uint64_t", "timestamp"), name
