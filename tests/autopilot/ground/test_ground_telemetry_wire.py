"""The ground links' frames are pymavlink's own encoding of what the telemetry builders returned,
byte for byte, on unsigned and signed links, with each link's sequence number running on.

The links pack with the Codec's compiled framers (mavlink_dialect), not pymavlink's
MAVLink_message.pack; this pins that the wire did not change: every stream message of every poll
of a hovering vehicle (both stream profiles, every builder that has something to say) is packed
again by pymavlink with the frame's sequence number (and, signed, its link id and timestamp) and
compared with what went out."""

from __future__ import annotations

import copy

from mavlink_dialect import mavlink as M
from mavlink_dialect import signing_timestamp

KEY = bytes(range(1, 33))
T0 = signing_timestamp(1_750_000_000.0)


def _frames(data: bytes) -> list[bytes]:
    out, pos = [], 0
    while pos < len(data):
        assert data[pos] == 0xFD  # the ground links speak MAVLink 2 only
        size = 12 + data[pos + 1] + (13 if data[pos + 2] & 1 else 0)
        out.append(data[pos:pos + size])
        pos += size
    return out


def _pymavlink_frame(msg, frame: bytes) -> bytes:
    """pymavlink's frame of `msg` from the vehicle (system 1, component 1) with the sequence number
    (and signature link id and timestamp) of `frame`."""
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.seq = frame[4]
    if frame[2] & 1:
        mav.signing.secret_key = KEY
        mav.signing.sign_outgoing = True
        mav.signing.link_id = frame[-13]
        mav.signing.timestamp = int.from_bytes(frame[-12:-6], "little")
    return copy.deepcopy(msg).pack(mav)  # pymavlink's pack stores its frame in the message


def _record_streams(sim) -> dict:
    """{link name: [messages its streams built during the current poll]}, filled as poll runs."""
    built: dict[str, list] = {name: [] for name in sim.links}
    current = []
    for name, link in sim.links.items():
        due = link.streams.due

        def due_on(now_us, due=due, name=name):
            current[:] = [name]
            return due(now_us)

        link.streams.due = due_on
    builders = sim.ground.telemetry.builders
    for mid, b in list(builders.items()):
        def recording(now_us, b=b):
            m = b(now_us)
            if m is not None:
                built[current[0]].append(copy.deepcopy(m))
            return m

        builders[mid] = recording
    return built


def _check_polls(sim, built, seconds: float, signed: bool, seqs: dict) -> set:
    types = set()
    end = sim.now_us + int(seconds * 1e6)
    sim.next_poll_us = end + 1  # the fixture's own polls are replaced by the ones below
    while sim.now_us < end:
        t = sim.now_us
        for lst in built.values():
            lst.clear()
        out = sim.ground.poll(t)
        for link, data in out.items():
            frames = _frames(data)
            streams = built[link.name]
            assert len(frames) >= len(streams)
            for frame in frames:
                assert bool(frame[2] & 1) == signed
                if link.name in seqs:
                    assert frame[4] == (seqs[link.name] + 1) % 256
                seqs[link.name] = frame[4]
            # the stream messages come last, in the order they were built
            for msg, frame in zip(streams, frames[len(frames) - len(streams):]):
                assert frame == _pymavlink_frame(msg, frame), (link.name, msg.get_type())
                types.add(msg.get_type())
            # and the rest (replies, texts) too: packed again by pymavlink from what was decoded
            for frame in frames[:len(frames) - len(streams)]:
                (decoded,) = sim.clients[link.name].parse(frame, final=True)
                assert frame == _pymavlink_frame(decoded, frame), (link.name, decoded.get_type())
        sim.step(5)  # 10 ms
    return types


def test_every_telemetry_frame_is_pymavlinks_own_encoding_unsigned_and_signed(make_sim):
    sim = make_sim("hover", in_air=True)
    sim.fly(0.5)
    seqs: dict[str, int] = {}
    built = _record_streams(sim)
    types = _check_polls(sim, built, 2.1, False, seqs)  # the slowest streams are 0.5 Hz
    # every stream of both profiles that has a source while hovering went through the check
    assert {"HEARTBEAT", "SYS_STATUS", "ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT",
            "GPS_RAW_INT", "ODOMETRY", "HIGHRES_IMU", "ALTITUDE", "VFR_HUD", "EXTENDED_SYS_STATE", "ESTIMATOR_STATUS",
            "BATTERY_STATUS", "HOME_POSITION", "SYSTEM_TIME", "MISSION_CURRENT", "ATTITUDE_TARGET",
            "POSITION_TARGET_LOCAL_NED", "POSITION_TARGET_GLOBAL_INT", "SERVO_OUTPUT_RAW", "GPS_GLOBAL_ORIGIN",
            "TIMESYNC", "PING", "SCALED_PRESSURE", "END_EFFECTOR_STATE", "ARM_JOINT_STATE"} <= types
    # With a key (SETUP_SIGNING from the ground station, taken while disarmed) every link signs: the
    # same check on a vehicle provisioned before its in-air start
    sim = make_sim("hover")
    sim.send(M.MAVLink_setup_signing_message(1, 1, list(KEY), T0), link="gcs")
    assert sim.ground.signing.active
    sim.commander.arm_in_air()
    sim.fly(0.5)
    signed_types = _check_polls(sim, _record_streams(sim), 1.0, True, {})
    assert {"ATTITUDE", "ODOMETRY", "HIGHRES_IMU", "SYS_STATUS", "END_EFFECTOR_STATE", "GLOBAL_POSITION_INT"} \
        <= signed_types
