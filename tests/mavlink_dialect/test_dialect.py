"""The aerial_manipulation dialect: build-time generation, standalone XML, ids and fields, and the sans-IO Codec."""

from __future__ import annotations

import copy
import math
import os
import random
import shutil
import struct
import subprocess
import sys
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

import mavlink_dialect
from mavlink_dialect import DIALECT_XML, STANDALONE_XML, Codec, generate, mavlink

REPO = Path(__file__).resolve().parents[2]
PYMAVLINK_V20 = generate.pymavlink_definitions_dir()

# The documented contract: (field, type, units, enum) in wire-independent (XML) order.
MESSAGES = {
    45000: (
        "ARM_JOINT_STATE",
        [
            ("time_usec", "uint64_t", "us", None),
            ("joint_count", "uint8_t", None, None),
            ("position", "float[4]", "rad", None),
            ("velocity", "float[4]", "rad/s", None),
            ("effort", "float[4]", "N.m", None),
        ],
    ),
    45001: (
        "END_EFFECTOR_STATE",
        [
            ("time_usec", "uint64_t", "us", None),
            ("position", "float[3]", "m", None),
            ("q", "float[4]", None, None),
            ("target", "float[3]", "m", None),
            ("target_yaw", "float", "rad", None),
            ("target_pitch", "float", "rad", None),
            ("position_error", "float", "m", None),
            ("attitude_error", "float", "rad", None),
            ("status", "uint8_t", None, "EE_STATUS"),
        ],
    ),
    45002: (
        "SET_END_EFFECTOR_POSITION_TARGET",
        [
            ("time_boot_ms", "uint32_t", "ms", None),
            ("target_system", "uint8_t", None, None),
            ("target_component", "uint8_t", None, None),
            ("coordinate_frame", "uint8_t", None, "MAV_FRAME"),
            ("type_mask", "uint16_t", None, "EE_TARGET_TYPEMASK"),
            ("x", "float", "m", None),
            ("y", "float", "m", None),
            ("z", "float", "m", None),
            ("lat_int", "int32_t", "degE7", None),
            ("lon_int", "int32_t", "degE7", None),
            ("yaw", "float", "rad", None),
            ("pitch", "float", "rad", None),
        ],
    ),
    45003: (
        "SIM_GROUND_TRUTH",
        [
            ("time_usec", "uint64_t", "us", None),
            ("position", "float[3]", "m", None),
            ("velocity", "float[3]", "m/s", None),
            ("acceleration", "float[3]", "m/s/s", None),
            ("q", "float[4]", None, None),
            ("angular_velocity", "float[3]", "rad/s", None),
            ("joint_position", "float[4]", "rad", None),
            ("joint_velocity", "float[4]", "rad/s", None),
        ],
    ),
}
COMMAND_ID = 45080
COMMAND_NAME = "MAV_CMD_NAV_END_EFFECTOR_WAYPOINT"
COMMAND_PARAMS = {  # index: (label, units)
    1: ("Hold", "s"),
    2: ("Accept Radius", "m"),
    3: ("Pitch", "deg"),
    4: ("Yaw", "deg"),
    5: ("Latitude/X", None),
    6: ("Longitude/Y", None),
    7: ("Altitude/Z", "m"),
}
NAN = float("nan")


# ---------------------------------------------------------------------------------------------- generation


def test_installed_module_matches_a_fresh_generation(tmp_path):
    fresh = generate.generate(tmp_path)
    installed = Path(mavlink.__file__)
    assert fresh.name == installed.name == "aerial_manipulation.py"
    assert fresh.read_bytes() == installed.read_bytes(), (
        f"{installed} is stale (XML or pymavlink changed since the build): run `make setup` (pip install -e .) "
        "or `python -m mavlink_dialect.generate`"
    )


def test_generated_module_is_the_mavlink2_dialect():
    assert mavlink.WIRE_PROTOCOL_VERSION == "2.0"
    assert mavlink.DIALECT == "aerial_manipulation"
    assert os.environ["MAVLINK20"] == "1"
    assert mavlink.MAVLINK_MSG_ID_HEARTBEAT == 0 and mavlink.MAVLINK_MSG_ID_HIL_SENSOR == 107  # common.xml folded in


def test_include_closure_comes_from_pymavlink():
    assert generate.include_closure(DIALECT_XML, PYMAVLINK_V20) == ["common.xml", "standard.xml", "minimal.xml"]


def test_invalid_xml_is_reported_not_exited(tmp_path):
    bad = tmp_path / "aerial_manipulation.xml"
    text = DIALECT_XML.read_text().replace('type="uint8_t" name="joint_count"', 'type="uint9_t" name="joint_count"')
    bad.write_text(text)
    with pytest.raises(generate.DialectGenerationError, match="uint9_t"):
        generate.generate(tmp_path / "out", bad)
    assert not (tmp_path / "out" / "aerial_manipulation.py").exists()


def test_package_imports_without_generated_module_and_cli_generates_it(tmp_path):
    pkg = tmp_path / "mavlink_dialect"
    pkg.mkdir()
    for name in ("__init__.py", "generate.py", "aerial_manipulation.xml", "aerial_manipulation_standalone.xml"):
        shutil.copyfile(DIALECT_XML.parent / name, pkg / name)
    env = dict(os.environ, PYTHONPATH=str(tmp_path))
    probe = (
        "import mavlink_dialect\n"
        "try:\n"
        "    from mavlink_dialect import mavlink\n"
        "except ImportError as e:\n"
        "    print('IMPORTERROR', e)\n"
    )
    out = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "IMPORTERROR" in out.stdout and "run `make setup` (pip install -e .)" in out.stdout

    check = subprocess.run([sys.executable, "-m", "mavlink_dialect.generate", "--check"], cwd=tmp_path, env=env)
    assert check.returncode == 1
    gen = subprocess.run(
        [sys.executable, "-m", "mavlink_dialect.generate"], cwd=tmp_path, env=env, capture_output=True, text=True
    )
    assert gen.returncode == 0, gen.stderr
    assert (pkg / "aerial_manipulation.py").read_bytes() == Path(mavlink.__file__).read_bytes()
    check = subprocess.run([sys.executable, "-m", "mavlink_dialect.generate", "--check"], cwd=tmp_path, env=env)
    assert check.returncode == 0


def test_build_configuration():
    project = tomllib.loads((REPO / "pyproject.toml").read_text())
    assert any(r.replace(" ", "").startswith("pymavlink>=") for r in project["build-system"]["requires"])
    wheel = project["tool"]["hatch"]["build"]["targets"]["wheel"]
    assert "mavlink_dialect" in wheel["packages"]
    assert "mavlink_dialect/aerial_manipulation.py" in wheel["artifacts"]
    assert (REPO / project["tool"]["hatch"]["build"]["hooks"]["custom"].get("path", "hatch_build.py")).is_file()
    ignored = (REPO / ".gitignore").read_text().split()
    assert "mavlink_dialect/aerial_manipulation.py" in ignored


# ---------------------------------------------------------------------------------------------- standalone XML


def test_standalone_xml_is_the_committed_output():
    assert STANDALONE_XML.read_text(encoding="utf-8") == generate.standalone_xml_text(), (
        "aerial_manipulation_standalone.xml is stale: run `python -m mavlink_dialect.generate --standalone`"
    )


def test_standalone_xml_is_self_contained_and_wire_identical():
    from pymavlink.generator import mavparse

    text = STANDALONE_XML.read_text(encoding="utf-8")
    assert "<include" not in text
    root = ET.fromstring(text.encode())
    assert root.findall("include") == []
    main = ET.parse(DIALECT_XML).getroot()
    assert [ET.tostring(e) for e in root.find("enums")] == [ET.tostring(e) for e in main.find("enums")]
    assert [ET.tostring(m) for m in root.find("messages")] == [ET.tostring(m) for m in main.find("messages")]

    # Same CRC_EXTRA (what MAVSDK computes from it) as the generated module's.
    parsed = mavparse.MAVXML(str(STANDALONE_XML), mavparse.PROTOCOL_2_0)
    assert {m.id: m.crc_extra for m in parsed.message} == {i: mavlink.mavlink_map[i].crc_extra for i in MESSAGES}


def test_standalone_xml_validates_against_the_mavlink_schema():
    lxml_etree = pytest.importorskip("lxml.etree")
    from pymavlink.generator import mavgen

    # As mavgen validates by default (strict_units=False): "N.m" (joint torque) is not in MAVLink's strict unit list.
    schema_doc = lxml_etree.parse(mavgen.schemaFile)
    for elem in schema_doc.iterfind('xs:attribute[@name="units"]', schema_doc.getroot().nsmap):
        elem.set("type", "xs:string")
    schema = lxml_etree.XMLSchema(schema_doc)
    assert schema.validate(lxml_etree.parse(str(STANDALONE_XML))), schema.error_log


# ---------------------------------------------------------------------------------------------- ids and fields


@pytest.mark.parametrize("msg_id", sorted(MESSAGES))
def test_message_ids_fields_and_units(msg_id):
    name, fields = MESSAGES[msg_id]
    cls = mavlink.mavlink_map[msg_id]
    assert cls.msgname == name and getattr(mavlink, f"MAVLINK_MSG_ID_{name}") == msg_id
    assert 45000 <= msg_id <= 45099
    assert cls.fieldnames == [f[0] for f in fields]
    array_length = dict(zip(cls.ordered_fieldnames, cls.array_lengths))  # array_lengths is in wire order
    types = [t if array_length[f] == 0 else f"{t}[{array_length[f]}]" for f, t in zip(cls.fieldnames, cls.fieldtypes)]
    assert types == [f[1] for f in fields]
    assert cls.fieldunits_by_name == {f[0]: f[2] for f in fields if f[2]}
    assert cls.fieldenums_by_name == {f[0]: f[3] for f in fields if f[3]}


def test_command_and_enums():
    assert getattr(mavlink, COMMAND_NAME) == COMMAND_ID
    entry = mavlink.enums["MAV_CMD"][COMMAND_ID]
    assert entry.name == COMMAND_NAME and entry.has_location
    assert entry.label == {i: label for i, (label, _) in COMMAND_PARAMS.items()}
    xml_entry = ET.parse(DIALECT_XML).getroot().find(f"enums/enum[@name='MAV_CMD']/entry[@value='{COMMAND_ID}']")
    assert xml_entry.get("isDestination") == "true"
    assert {int(p.get("index")): (p.get("label"), p.get("units")) for p in xml_entry.findall("param")} == COMMAND_PARAMS
    assert COMMAND_ID <= 0xFFFF  # fits COMMAND_LONG/MISSION_ITEM_INT.command
    assert {v: e.name for v, e in mavlink.enums["EE_STATUS"].items() if not e.name.endswith("_ENUM_END")} == {
        0: "EE_STATUS_IDLE", 1: "EE_STATUS_MOVING", 2: "EE_STATUS_REACHED", 3: "EE_STATUS_UNREACHABLE",
    }
    assert mavlink.enums["EE_TARGET_TYPEMASK"].bitmask
    assert mavlink.EE_TARGET_TYPEMASK_YAW_IGNORE == 1 and mavlink.EE_TARGET_TYPEMASK_PITCH_IGNORE == 2


def _bundled_definitions():
    """(file, message ids, message names, MAV_CMD values, MAV_CMD names, enum names) of every bundled v20 XML."""
    out = []
    for xml in sorted(PYMAVLINK_V20.glob("*.xml")):
        root = ET.parse(xml).getroot()
        messages = root.findall("messages/message")
        cmds = root.findall("enums/enum[@name='MAV_CMD']/entry")
        out.append((
            xml.name,
            {int(m.get("id")) for m in messages},
            {m.get("name") for m in messages},
            {int(e.get("value"), 0) for e in cmds},
            {e.get("name") for e in cmds},
            {e.get("name") for e in root.findall("enums/enum")} - {"MAV_CMD"},
        ))
    return out


def test_ids_and_names_do_not_collide_with_pymavlink_bundled_dialects():
    bundled = _bundled_definitions()
    assert len(bundled) > 10 and any(name == "all.xml" for name, *_ in bundled)
    ours = ET.parse(DIALECT_XML).getroot()
    our_enums = {e.get("name") for e in ours.findall("enums/enum")} - {"MAV_CMD"}
    for name, ids, names, cmd_values, cmd_names, enum_names in bundled:
        assert not ids & set(MESSAGES), name
        assert not names & {n for n, _ in MESSAGES.values()}, name
        assert COMMAND_ID not in cmd_values and COMMAND_NAME not in cmd_names, name
        assert not enum_names & our_enums, name


# ---------------------------------------------------------------------------------------------- Codec


def _f32(x):
    return struct.unpack("<f", struct.pack("<f", x))[0]


def _same(a, b):
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float):
        return (math.isnan(a) and math.isnan(b)) if math.isnan(a) else _f32(a) == b
    return a == b


def _samples():
    m = mavlink
    return [
        m.MAVLink_arm_joint_state_message(
            123456789012, 2, [0.5, -1.25, NAN, NAN], [0.125, 2.0, NAN, NAN], [0.3, -0.7, NAN, NAN]
        ),
        m.MAVLink_end_effector_state_message(
            2_000_000, [1.0, -2.0, -3.5], [1.0, 0.0, 0.0, 0.0], [1.5, -2.0, -3.0], 0.25, NAN, 0.015, 0.002,
            m.EE_STATUS_MOVING,
        ),
        m.MAVLink_set_end_effector_position_target_message(
            4242, 1, 1, m.MAV_FRAME_GLOBAL_INT, m.EE_TARGET_TYPEMASK_PITCH_IGNORE, 0.0, 0.0, 12.5, 473977418, 85455939,
            1.5, 0.0,
        ),
        m.MAVLink_sim_ground_truth_message(
            7_000_004, [0.1, 0.2, -1.0], [0.0, 0.5, -0.25], [0.0, 0.0, -9.81], [0.999, 0.01, 0.02, 0.03],
            [0.001, -0.002, 0.003], [0.4, -0.3, NAN, NAN], [0.0, 0.1, NAN, NAN],
        ),
        m.MAVLink_hil_sensor_message(
            1_000_000, 0.1, -0.2, -9.80665, 0.01, 0.02, -0.03, 0.2, 0.01, 0.4, 1013.25, 0.0, 12.5, 21.0, 0x1FFF, 1,
        ),
        m.MAVLink_hil_actuator_controls_message(1_000_000, [0.5, 0.6, 0.7, 0.8, 0.1, -0.2] + [0.0] * 10, 129, 1),
    ]


def _assert_same_message(tx, rx):
    assert type(rx) is type(tx)
    for field in tx.get_fieldnames():
        sent, got = getattr(tx, field), getattr(rx, field)
        assert _same(sent, got), (tx.get_type(), field, sent, got)


@pytest.mark.parametrize("index", range(len(_samples())), ids=[s.get_type() for s in _samples()])
def test_round_trip_mavlink2(index):
    tx, rx = Codec(1, 1), Codec(255, 190)
    msg = _samples()[index]
    frame = tx.pack(msg)
    assert frame[0] == 0xFD  # MAVLink 2 magic
    assert frame[1] == len(frame) - 12  # unsigned: 10-byte header + payload + CRC
    assert frame[7] | frame[8] << 8 | frame[9] << 16 == msg.get_msgId()
    assert (frame[5], frame[6]) == (1, 1)
    (decoded,) = rx.parse(frame)
    _assert_same_message(msg, decoded)
    assert decoded.get_srcSystem() == 1 and decoded.get_srcComponent() == 1
    assert rx.bad_frames == 0 and rx.stats()["packets_received"] == 1


def test_hil_sensor_id_extension_survives():
    tx, rx = Codec(1, 1), Codec(1, 200)
    for sensor_id in (0, 1, 2):
        msg = mavlink.MAVLink_hil_sensor_message(
            5, 0.0, 0.0, -9.8, 0.0, 0.0, 0.0, 0.2, 0.0, 0.4, 1013.0, 0.0, 0.0, 20.0, 7, sensor_id
        )
        (decoded,) = rx.parse(tx.pack(msg))
        assert decoded.id == sensor_id


def test_sequence_number_and_stats():
    tx = Codec(1, 1)
    frames = [tx.pack(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)) for _ in range(300)]
    assert [f[4] for f in frames[:3]] == [0, 1, 2] and frames[256][4] == 0
    assert tx.stats()["packets_sent"] == 300 and tx.stats()["bytes_sent"] == sum(map(len, frames))
    rx = Codec(255, 190)
    assert len(rx.parse(b"".join(frames))) == 300
    assert rx.stats()["bytes_received"] == sum(map(len, frames)) and rx.stats()["pending_bytes"] == 0


def _random_message(rng: random.Random, msgtype):
    """A `msgtype` message with random in-range values; about a third of the fields (often the
    trailing extensions, which MAVLink 2 truncates) zero."""
    ints = {"B": (0, 255), "b": (-128, 127), "H": (0, 65535), "h": (-32768, 32767), "I": (0, 2**32 - 1),
            "i": (-(2**31), 2**31 - 1), "Q": (0, 2**64 - 1), "q": (-(2**63), 2**63 - 1)}
    codes = dict(zip(msgtype.ordered_fieldnames, msgtype.native_format.decode()[1:]))
    lengths = dict(zip(msgtype.ordered_fieldnames, msgtype.lengths))
    zero_tail = rng.random() < 0.5

    def value(code, k):
        if rng.random() < 0.3 or (zero_tail and k >= len(msgtype.fieldnames) // 2):
            return 0.0 if code in "fd" else 0
        if code in "fd":
            return rng.choice([NAN, math.inf, rng.uniform(-1e4, 1e4), rng.uniform(-1e-3, 1e-3)])
        lo, hi = ints[code]
        return rng.randint(lo, hi)

    args = []
    for k, name in enumerate(msgtype.fieldnames):
        code, n = codes[name], lengths[name]
        if code == "c":
            args.append(bytes(rng.randint(32, 126) for _ in range(rng.randint(0, n))))
        else:
            args.append(value(code, k) if n == 1 else [value(code, k) for _ in range(n)])
    return msgtype(*args)


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
def test_codec_frames_are_pymavlinks_for_every_message_type(signed):
    """Codec.pack compiles a framer per message type: its frames are pymavlink's own, byte for
    byte, for every type of the dialect, with the sequence number running on (and wrapping) and,
    on a signing codec, the same signatures."""
    rng = random.Random(45000 + signed)
    codec = Codec(42, 191)
    ref = mavlink.MAVLink(None, srcSystem=42, srcComponent=191)
    if signed:
        key = bytes(range(32))
        state, ref_state = mavlink.MAVLinkSigning(), mavlink.MAVLinkSigning()
        for st in (state, ref_state):
            st.secret_key, st.timestamp, st.sign_outgoing = key, 123_456_789, True
        codec.enable_signing(state, link_id=3)
        ref.signing = ref_state
        ref_state.link_id = 3
    for round_ in range(3):
        for msg_id in sorted(mavlink.mavlink_map):
            msgtype = mavlink.mavlink_map[msg_id]
            msg = _random_message(rng, msgtype)
            want = copy.deepcopy(msg).pack(ref)  # pymavlink's pack stores its frame in the message
            ref.seq = (ref.seq + 1) % 256
            assert codec.pack(msg) == want, (msgtype.msgname, round_)
    assert codec.mav.seq == ref.seq == (3 * len(mavlink.mavlink_map)) % 256


def _frames():
    tx = Codec(1, 1)
    return tx, [tx.pack(m) for m in _samples()]


def test_garbage_truncated_and_bad_crc_are_counted_and_skipped():
    tx, (f_arm, f_ee, f_target, f_truth, f_sensor, f_act) = _frames()
    bad_crc = bytearray(f_truth)
    bad_crc[-1] ^= 0x5A
    garbage = bytes(range(0x20, 0x7F))  # no magic byte
    assert 0xFD not in bad_crc[1:] and 0xFE not in bad_crc[1:]
    stream = garbage + f_arm + f_sensor[:30] + f_ee + bytes(bad_crc) + f_target + f_act
    for chunking in ("whole", "bytewise"):
        rx = Codec(255, 190)
        if chunking == "whole":
            got = rx.parse(stream)
        else:
            got = [m for i in range(len(stream)) for m in rx.parse(stream[i : i + 1])]
        assert [m.get_type() for m in got] == [
            "ARM_JOINT_STATE", "END_EFFECTOR_STATE", "SET_END_EFFECTOR_POSITION_TARGET", "HIL_ACTUATOR_CONTROLS",
        ], chunking
        assert rx.bad_frames == 3  # garbage, truncated HIL_SENSOR, bad-CRC SIM_GROUND_TRUTH
        assert rx.stats()["bad_bytes"] == len(garbage) + 30 + len(bad_crc)
        assert not any(isinstance(m, (mavlink.MAVLink_bad_data, mavlink.MAVLink_unknown)) for m in got)


def test_partial_frames_wait_for_the_next_call():
    _, frames = _frames()
    rx = Codec(255, 190)
    data = frames[0] + frames[1]
    assert rx.parse(data[:10]) == []
    assert rx.stats()["pending_bytes"] == 10
    got = rx.parse(data[10 : len(frames[0]) + 5])
    assert [m.get_type() for m in got] == ["ARM_JOINT_STATE"]
    got = rx.parse(data[len(frames[0]) + 5 :])
    assert [m.get_type() for m in got] == ["END_EFFECTOR_STATE"]
    assert rx.bad_frames == 0


def test_stray_magic_is_held_until_disproved_or_final():
    _, frames = _frames()
    hb = Codec(1, 1).pack(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3))
    fake = b"\xfd\xff\x00"  # claims a 267-byte frame
    rx = Codec(255, 190)
    assert rx.parse(fake + hb) == []  # held: could still be a long frame
    assert [m.get_type() for m in rx.parse(b"", final=True)] == ["HEARTBEAT"]
    assert rx.bad_frames == 1 and rx.stats()["pending_bytes"] == 0
    rx = Codec(255, 190)
    got = rx.parse(fake + hb) + rx.parse(b"".join(frames * 2))  # enough bytes arrive to disprove the fake frame
    assert [m.get_type() for m in got] == ["HEARTBEAT"] + [m.get_type() for m in _samples()] * 2
    assert rx.bad_frames == 1


def test_unknown_ids_and_bad_incompat_flags_are_rejected_without_losing_the_next_frame():
    from pymavlink.dialects.v20 import ardupilotmega

    apm = ardupilotmega.MAVLink(None, srcSystem=1, srcComponent=1)
    foreign = ardupilotmega.MAVLink_ahrs_message(0.1, 0.2, 0.3, 0.01, 0.02, 0.5, 0.6).pack(apm)  # id 163, not in common
    flagged = bytearray(Codec(1, 1).pack(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)))
    flagged[2] = 0x02  # an incompat flag nobody defined
    _, frames = _frames()
    rx = Codec(255, 190)
    got = rx.parse(foreign + frames[0] + bytes(flagged) + frames[1], final=True)
    assert [m.get_type() for m in got] == ["ARM_JOINT_STATE", "END_EFFECTOR_STATE"]
    assert rx.bad_frames == 2 and rx.stats()["unknown_ids"] >= 1


def test_signed_and_mavlink1_frames_decode():
    tx = Codec(1, 1)
    v1 = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(tx.mav, force_mavlink1=True)
    assert v1[0] == 0xFE
    tx.mav.signing.secret_key = bytes(range(32))
    tx.mav.signing.sign_outgoing = True
    signed = tx.pack(_samples()[0])
    assert signed[2] & 0x01 and len(signed) == 10 + signed[1] + 2 + 13
    rx = Codec(255, 190)
    got = rx.parse(v1 + signed)
    assert [m.get_type() for m in got] == ["HEARTBEAT", "ARM_JOINT_STATE"]
    _assert_same_message(_samples()[0], got[1])


def test_parse_never_raises_on_random_bytes():
    rng = random.Random(20250101)
    _, frames = _frames()
    for trial in range(200):
        rx = Codec(255, 190)
        size = rng.choice([1, 2, 3, 10, 100, 1000, 5000])
        noise = rng.randbytes(size)
        if trial % 3 == 0:  # magic-rich noise
            noise = bytes(rng.choice(b"\xfd\xfe\x00\x01\xff") if rng.random() < 0.3 else b for b in noise)
        pos = 0
        while pos < len(noise):
            step = rng.randint(1, 300)
            for m in rx.parse(noise[pos : pos + step]):
                assert not isinstance(m, (mavlink.MAVLink_bad_data, mavlink.MAVLink_unknown))
            pos += step
        # Whatever the noise left behind, the next valid frames decode (after the end of the "datagram").
        tail = frames[0] + frames[4]
        got = rx.parse(tail, final=True)
        assert [m.get_type() for m in got][-2:] == ["ARM_JOINT_STATE", "HIL_SENSOR"], trial
        assert rx.stats()["pending_bytes"] == 0


def test_frames_cut_at_every_offset_between_garbage():
    rng = random.Random(7)
    _, frames = _frames()
    hb = Codec(3, 1).pack(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    follow = frames[1] + hb
    for frame in (frames[0], frames[4], frames[5], hb):
        for cut in range(len(frame) + 1):
            garbage = rng.randbytes(rng.randint(0, 40))
            data = rng.randbytes(rng.randint(0, 40)) + frame[:cut] + garbage + follow
            rx = Codec(255, 190)
            got = []
            pos = 0
            while pos < len(data):
                step = rng.randint(1, 64)
                got += rx.parse(data[pos : pos + step])
                pos += step
            got += rx.parse(b"", final=True)
            types = [m.get_type() for m in got]
            assert types[-2:] == ["END_EFFECTOR_STATE", "HEARTBEAT"], (len(frame), cut, types)
            if cut < len(frame) and cut > 0:
                assert rx.bad_frames >= 1


# ---------------------------------------------------------------------------------------------- mavutil


def test_register_with_mavutil_reads_a_tlog(tmp_path):
    from pymavlink import mavutil

    saved = (mavutil.mavlink, mavutil.current_dialect)
    try:
        mavlink_dialect.register_with_mavutil()
        tx = Codec(1, 1)
        path = tmp_path / "x.tlog"
        with open(path, "wb") as f:
            for i, msg in enumerate(_samples()[:4]):
                f.write(struct.pack(">Q", 1_700_000_000_000_000 + i * 1000) + tx.pack(msg))
        log = mavutil.mavlink_connection(str(path), dialect="aerial_manipulation")
        got = []
        while (m := log.recv_match()) is not None:
            got.append(m.get_type())
        log.close()
        assert got == ["ARM_JOINT_STATE", "END_EFFECTOR_STATE", "SET_END_EFFECTOR_POSITION_TARGET", "SIM_GROUND_TRUTH"]
    finally:
        mavutil.mavlink, mavutil.current_dialect = saved
