"""SimFrames (the simulator link's fixed-layout frames) against the Codec: the same bytes out, the
same fields in, and the Codec's robustness for everything that is not a clean fast frame."""

from __future__ import annotations

import math
import random
import struct

import pytest

from mavlink_dialect import Codec, mavlink
from mavlink_dialect.simframes import SimFrames

NAN = math.nan
M = mavlink
FAST = (M.MAVLINK_MSG_ID_HIL_SENSOR, M.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS, M.MAVLINK_MSG_ID_ODOMETRY,
        M.MAVLINK_MSG_ID_HIL_GPS, M.MAVLINK_MSG_ID_ARM_JOINT_STATE, M.MAVLINK_MSG_ID_SIM_GROUND_TRUTH,
        M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION)


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def _random_fields(rng: random.Random, msg_id: int) -> dict:
    """Random values of every field, in range for its wire type; some trailing fields zero."""
    t = M.mavlink_map[msg_id]
    out = {}
    fmt_of = dict(zip(t.ordered_fieldnames, [c for c in t.native_format.decode()[1:]]))
    length_of = dict(zip(t.ordered_fieldnames, t.lengths))
    for name in t.fieldnames:
        code, n = fmt_of[name], length_of[name]

        def one():
            if rng.random() < 0.2:
                return 0
            if code in "fd":
                return rng.choice([NAN, rng.uniform(-1e3, 1e3)])
            lo, hi = {"B": (0, 255), "b": (-128, 127), "H": (0, 65535), "h": (-32768, 32767), "I": (0, 2**32 - 1),
                      "i": (-(2**31), 2**31 - 1), "Q": (0, 2**64 - 1), "q": (-(2**63), 2**63 - 1)}[code]
            return rng.randint(lo, hi)

        out[name] = one() if n == 1 else [one() for _ in range(n)]
    return out


def _same(a, b) -> bool:
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and math.isnan(a):
        return isinstance(b, float) and math.isnan(b)
    return (_f32(a) == b) if isinstance(a, float) else a == b


@pytest.mark.parametrize("msg_id", FAST, ids=[M.mavlink_map[i].msgname for i in FAST])
def test_packed_frames_are_the_codecs_byte_for_byte_and_parse_to_the_same_fields(msg_id):
    rng = random.Random(msg_id)
    ref, fast_codec = Codec(7, 200), Codec(7, 200)
    pack = SimFrames(fast_codec, FAST).packer(msg_id)
    rx_ref, rx_fast = Codec(1, 1), SimFrames(Codec(1, 1), FAST)
    for _ in range(50):
        fields = _random_fields(rng, msg_id)
        a = ref.pack(M.mavlink_map[msg_id](**fields))
        b = pack(**fields)
        assert a == b
        (m_ref,) = rx_ref.parse(a)
        (m_fast,) = rx_fast.parse(b)
        assert m_fast.get_msgId() == msg_id and m_fast.get_type() == m_ref.get_type()
        assert (m_fast.get_srcSystem(), m_fast.get_srcComponent()) == (m_ref.get_srcSystem(),
                                                                       m_ref.get_srcComponent()) == (7, 200)
        for name in m_ref.get_fieldnames():
            assert _same(getattr(m_ref, name), getattr(m_fast, name)), name
    assert ref.stats()["packets_sent"] == fast_codec.stats()["packets_sent"] == 50
    assert rx_fast.fast_parsed == 50 and rx_fast.codec.bad_frames == 0


def _stream(rng: random.Random):
    """A mixed stream: fast frames, Codec-only frames (heartbeat, command), garbage and bad CRCs."""
    tx = Codec(1, 200)
    frames = SimFrames(tx, FAST)
    expected, chunks = [], []
    for _ in range(300):
        r = rng.random()
        if r < 0.6:
            mid = rng.choice(FAST)
            fields = _random_fields(rng, mid)
            chunks.append(frames.packer(mid)(**fields))
            expected.append(mid)
        elif r < 0.75:
            msg = M.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3) if rng.random() < 0.5 else \
                M.MAVLink_command_long_message(1, 1, 511, 0, 45003, 2000, 0, 0, 0, 0, 0)
            chunks.append(tx.pack(msg))
            expected.append(msg.get_msgId())
        elif r < 0.9:
            chunks.append(bytes(rng.choice(b"\xfd\x00\x01\xff\x07") for _ in range(rng.randint(1, 30))))
        else:
            mid = rng.choice(FAST)
            bad = bytearray(frames.packer(mid)(**_random_fields(rng, mid)))
            bad[-1] ^= 0x41
            chunks.append(bytes(bad))
    return b"".join(chunks), expected


@pytest.mark.parametrize("seed", range(3))
def test_a_mixed_stream_cut_anywhere_gives_what_the_codec_gives(seed):
    """Garbage, bad CRCs and other messages between fast frames, delivered in random pieces: the
    same messages in the same order as the Codec alone, and the same bad-frame count."""
    rng = random.Random(seed)
    data, expected = _stream(rng)
    ref = Codec(255, 0)
    want = [m.get_msgId() for m in ref.parse(data)]
    fast = SimFrames(Codec(255, 0), FAST)
    got, pos = [], 0
    while pos < len(data):
        n = rng.randint(1, 200)
        got += [m.get_msgId() for m in fast.parse(data[pos:pos + n])]
        pos += n
    assert got == want
    assert fast.codec.bad_frames == ref.bad_frames > 0
    assert set(expected) >= set(got)
    # once the Codec holds nothing, clean traffic is back on the fast path
    tx = SimFrames(Codec(1, 200), FAST)
    pack = tx.packer(M.MAVLINK_MSG_ID_HIL_SENSOR)
    before = fast.fast_parsed
    for i in range(40):
        assert [m.get_type() for m in fast.parse(pack(i, 0, 0, -9.8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 63, 0))] == \
            ["HIL_SENSOR"]
    assert fast.fast_parsed - before >= 35


def test_a_signing_codec_signs_the_fast_frames_too():
    codec = Codec(1, 200)
    codec.mav.signing.secret_key = bytes(range(32))
    codec.mav.signing.sign_outgoing = True
    frame = SimFrames(codec, FAST).packer(M.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS)(
        time_usec=5, controls=[0.5] * 16, mode=129, flags=1)
    assert frame[2] & 0x01  # signed
    rx = Codec(255, 0)
    rx.mav.signing.secret_key = bytes(range(32))
    (msg,) = SimFrames(rx, FAST).parse(frame)
    assert msg.get_type() == "HIL_ACTUATOR_CONTROLS" and msg.time_usec == 5


def test_ignored_ids_are_checked_and_skipped_on_the_fast_path_too():
    tx = SimFrames(Codec(1, 200), FAST)
    rx = SimFrames(Codec(255, 0), FAST)
    rx.codec.ignore_ids = frozenset({M.MAVLINK_MSG_ID_ARM_JOINT_STATE})
    joints = tx.packer(M.MAVLINK_MSG_ID_ARM_JOINT_STATE)(time_usec=1, joint_count=2, position=[0.0] * 4,
                                                          velocity=[0.0] * 4, effort=[0.0] * 4)
    sensor = tx.packer(M.MAVLINK_MSG_ID_HIL_SENSOR)(1, 0, 0, -9.8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 63, 0)
    got = rx.parse(joints + sensor)
    assert [m.get_type() for m in got] == ["HIL_SENSOR"] and rx.codec.ignored == 1


def test_a_link_that_checks_signatures_leaves_every_frame_to_the_codec():
    """With signing on (issue 11's Codec.enable_signing) an unsigned fast frame is the Codec's to
    refuse: the fast path never lets it through."""
    state = M.MAVLinkSigning()
    state.secret_key = bytes(range(32))
    rx = Codec(255, 0)
    rx.enable_signing(state, 0)  # unsigned frames are refused
    fast = SimFrames(rx, FAST)
    frame = SimFrames(Codec(1, 200), FAST).packer(M.MAVLINK_MSG_ID_HIL_SENSOR)(
        1, 0, 0, -9.8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 63, 0)
    assert fast.parse(frame) == [] and fast.fast_parsed == 0
