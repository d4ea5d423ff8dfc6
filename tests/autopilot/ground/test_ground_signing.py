"""Issue 11's acceptance, in-process with the real plant and fake time: with a key provisioned, at least
1000 unsigned, 1000 wrongly signed and 1000 replayed frames of every kind the issue tried from a stranger's
socket (PARAM_SET, MISSION_CLEAR_ALL, mode changes, SET_POSITION_TARGET, forced disarm, flight termination,
and SETUP_SIGNING itself) reach nothing while the vehicle hovers; the same commands signed with the key are
carried out.

    python -m pytest tests/autopilot/ground/test_ground_signing.py -s    # prints the table of counts

The legitimate ground station is the fixture's own client codecs (MAVSDK's ids 245/190), signing with the
key after it provisioned it with an unsigned SETUP_SIGNING (PX4: taken while no key is set)."""

from __future__ import annotations

import math
import random

import pytest

from mavlink_dialect import REJECT_BAD_SIGNATURE, REJECT_REPLAY, REJECT_UNSIGNED, Codec, _crc16, mavlink as M
from mavlink_dialect import signing_timestamp

KEY = bytes(range(1, 33))
ATTACKER_KEY = bytes(range(200, 232))
T0 = signing_timestamp(1_750_000_000.0)
MINUTE = 60 * 100_000
N = 1000  # frames per kind and category
ROUNDS = 100  # the attack is spread over this many 20 ms slices of the hover
FORCE = 21196
NAN = math.nan
CATEGORIES = {"unsigned": REJECT_UNSIGNED, "wrongly signed": REJECT_BAD_SIGNATURE, "replayed": REJECT_REPLAY}
PX4_MODE = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_SAFETY_ARMED


def custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


def cmd_long(cmd: int, *p, target=(1, 1)):
    p = list(p) + [NAN] * (7 - len(p))
    return M.MAVLink_command_long_message(target[0], target[1], cmd, 0, *p)


def cmd_int(cmd: int, *p, target=(1, 1)):
    p = list(p) + [NAN] * (4 - len(p))
    return M.MAVLink_command_int_message(target[0], target[1], M.MAV_FRAME_GLOBAL, cmd, 0, 0, *p, 0, 0, NAN)


def kinds(gain: float) -> dict[str, list]:
    """Every kind of frame the issue tried, in its variants (all addressed to vehicle 1)."""
    return {
        "PARAM_SET": [M.MAVLink_param_set_message(1, 1, b"POS_X_P", 0.1 * gain, M.MAV_PARAM_TYPE_REAL32),  # a detune
                      M.MAVLink_param_set_message(1, 1, b"ATT_RP_P", 0.0, M.MAV_PARAM_TYPE_REAL32)],
        "MISSION_CLEAR_ALL": [M.MAVLink_mission_clear_all_message(1, 1, 0),
                              M.MAVLink_mission_clear_all_message(1, 0, 0)],
        "mode change": [M.MAVLink_set_mode_message(1, PX4_MODE, custom_mode(4, 6)),  # AUTO.LAND
                        cmd_long(M.MAV_CMD_DO_SET_MODE, PX4_MODE, 4, 5),  # AUTO.RTL
                        cmd_long(M.MAV_CMD_DO_SET_MODE, PX4_MODE, 6, 0),  # OFFBOARD
                        cmd_long(M.MAV_CMD_NAV_LAND), cmd_long(M.MAV_CMD_NAV_RETURN_TO_LAUNCH)],
        "SET_POSITION_TARGET": [
            M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000,
                                                            1.0, 0.5, -2.5, 0, 0, 0, 0, 0, 0, 0, 0),
            M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111000111,
                                                            0, 0, 0, 2.0, 0, 1.0, 0, 0, 0, 0, 0)],
        "forced disarm": [cmd_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE),
                          cmd_int(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE)],
        "flight termination": [cmd_long(M.MAV_CMD_DO_FLIGHTTERMINATION, 1),
                               cmd_int(M.MAV_CMD_DO_FLIGHTTERMINATION, 1)],
        "SETUP_SIGNING": [M.MAVLink_setup_signing_message(1, 1, [0] * 32, 0),  # remove the key
                          M.MAVLink_setup_signing_message(1, 1, list(ATTACKER_KEY), T0 + 10 * MINUTE)],
    }


def signing_codec(sysid: int, compid: int, key: bytes, link_id: int, timestamp: int, check: bool = True) -> Codec:
    c = Codec(sysid, compid)
    st = M.MAVLinkSigning()
    st.secret_key, st.timestamp = key, timestamp
    c.enable_signing(st, link_id, None if check else (lambda mid: True))
    return c


def tampered(frame: bytes, rng: random.Random) -> bytes:
    """A genuinely signed frame with one payload bit flipped and its CRC made right again."""
    f = bytearray(frame)
    end = len(f) - 13
    f[rng.randrange(10, end - 2)] ^= 1 << rng.randrange(8)
    f[end - 2:end] = _crc16(bytes(f[1:end - 2]), M.mavlink_map[f[7] | f[8] << 8 | f[9] << 16].crc_extra) \
        .to_bytes(2, "little")
    return bytes(f)


def forged_signature(frame: bytes, rng: random.Random) -> bytes:
    return frame[:-6] + rng.randbytes(6)


def provision(sim) -> None:
    """The owner installs the key (unsigned: the vehicle has none yet) and signs from then on."""
    sim.send(M.MAVLink_setup_signing_message(1, 1, list(KEY), T0), link="gcs")
    assert sim.ground.signing.active
    sim.clients = {"api": signing_codec(245, 190, KEY, 10, T0), "gcs": signing_codec(245, 190, KEY, 11, T0)}


def mission_items(sim):
    home = sim.home
    lat, lon, alt = sim.commander.origin.to_global(home[0], home[1], home[2] - 2.0)
    return [sim.item(i, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, x=int(lat * 1e7) + 10 * i,
                     y=int(lon * 1e7), z=2.0) for i in range(3)]


def test_unsigned_wrongly_signed_and_replayed_frames_have_no_effect_and_signed_ones_do(make_sim):
    rng = random.Random(11)
    sim = make_sim("ground")
    sim.fly(0.5)
    provision(sim)
    policy = sim.ground.signing
    gain, att_gain = sim.params["POS_X_P"], sim.params["ATT_RP_P"]
    items = mission_items(sim)
    assert sim.upload(items).type == M.MAV_MISSION_ACCEPTED
    owner = sim.clients["gcs"]

    # The owner's own session on the ground, recorded by the attacker: each kind once, genuinely signed and
    # taken (on the ground most do nothing; the gain and the mission are put back afterwards).
    recorded: dict[str, list[bytes]] = {}
    for kind, msgs in kinds(gain).items():
        if kind == "SETUP_SIGNING":
            msgs = [M.MAVLink_setup_signing_message(1, 1, list(KEY), T0)]  # the owner refreshing its own key
        recorded[kind] = []
        for m in msgs:
            frame = owner.pack(m)
            sim.send_raw(frame, link="gcs")
            recorded[kind].append(frame)
    assert sim.params["POS_X_P"] == pytest.approx(0.1 * gain) and sim.params["ATT_RP_P"] == 0.0  # they were taken
    assert not sim.vehicle.missions.items(0)
    sim.param_set("POS_X_P", gain, link="gcs")
    sim.param_set("ATT_RP_P", att_gain, link="gcs")
    assert sim.set_mode(4, 3).result == M.MAV_RESULT_ACCEPTED
    assert sim.upload(items).type == M.MAV_MISSION_ACCEPTED
    sim.takeoff()
    assert sim.nav == "LOITER" and sim.armed and policy.state.secret_key == KEY

    # -- the attack: >= 1000 frames of each kind in each category while it hovers ----------------------
    strangers = [Codec(200, 1), Codec(245, 190)]  # a stranger, and one spoofing the ground station's ids
    attackers = [signing_codec(200, 1, ATTACKER_KEY, 0, T0 + 10 * MINUTE),
                 signing_codec(245, 190, ATTACKER_KEY, 11, T0 + 10 * MINUTE)]
    unsent_owner = signing_codec(245, 190, KEY, 12, T0 + 10 * MINUTE)  # genuine signatures, then altered
    old_session = signing_codec(245, 190, KEY, 99, T0 - 2 * MINUTE)  # recorded two minutes before the key's time

    def frames(kind: str, cat: str, k: int) -> tuple[bytes, str]:
        msgs = kinds(gain)[kind]
        m = msgs[k % len(msgs)]
        link = ("gcs", "api")[k % 2]
        if cat == "unsigned":
            if k % 3 == 2 and m.get_msgId() < 256:  # MAVLink 1 cannot carry a signature at all
                return m.pack(strangers[k % 2].mav, force_mavlink1=True), link
            return strangers[k % 2].pack(m), link
        if cat == "wrongly signed":
            if k % 3 == 0:
                return attackers[k % 2].pack(m), link
            genuine = unsent_owner.pack(m)
            return (tampered(genuine, rng) if k % 3 == 1 else forged_signature(genuine, rng)), link
        if k % 4 == 3:
            return old_session.pack(m), link
        rec = recorded[kind]
        return rec[k % len(rec)], link  # replayed on the link it was taken on, and on the other one

    counts = {(kind, cat): [0, 0, 0] for kind in kinds(gain) for cat in CATEGORIES}  # sent, refused, dispatched
    start = {"pos": sim.pos, "items": list(sim.vehicle.missions.items(0)),
             "gains": (sim.params["POS_X_P"], sim.params["ATT_RP_P"]),
             "mark": sim.mark(), "received": {n: lk.received for n, lk in sim.links.items()}}
    per_round = math.ceil(N / ROUNDS)
    for r in range(ROUNDS):
        for kind in kinds(gain):
            for cat, reason in CATEGORIES.items():
                for j in range(per_round):
                    data, link = frames(kind, cat, r * per_round + j)
                    before, got = policy.rejected[reason], sim.links[link].received
                    sim.send_raw(data, link=link)
                    c = counts[(kind, cat)]
                    c[0] += 1
                    c[1] += policy.rejected[reason] - before
                    c[2] += sim.links[link].received - got
        sim.fly(0.02)
    sim.fly(2.0)

    print(f"\n{'':<20}" + "".join(f" | {c:^26}" for c in CATEGORIES))
    print(f"{'kind':<20}" + " | sent   refused   effects" * len(CATEGORIES))
    for kind in kinds(gain):
        print(f"{kind:<20}" + "".join(" | {:>4} {:>9} {:>9}".format(*counts[(kind, c)]) for c in CATEGORIES))
    for (kind, cat), (sent, refused, dispatched) in counts.items():
        assert sent >= N and refused == sent and dispatched == 0, (kind, cat, sent, refused, dispatched)
    # Nothing happened: still armed, hovering in LOITER where it was, same gain, same mission, same key
    assert sim.armed and sim.nav == "LOITER" and policy.state.secret_key == KEY
    assert math.dist(sim.pos, start["pos"]) < 0.15, (sim.pos, start["pos"])
    assert (sim.params["POS_X_P"], sim.params["ATT_RP_P"]) == start["gains"] == (gain, att_gain)
    assert sim.vehicle.missions.items(0) == start["items"]
    assert {n: lk.received for n, lk in sim.links.items()} == start["received"]
    answers = [r for r in sim.log[start["mark"]:] if r.type in ("COMMAND_ACK", "PARAM_VALUE", "MISSION_ACK")]
    assert answers == []
    # ... and the rejections were visible: counted, reported in a STATUSTEXT and in SIGN_REJ
    total = sum(c[0] for c in counts.values())
    assert policy.rejected_total == total >= 21 * N
    texts = [r.msg.text for r in sim.log[start["mark"]:] if r.type == "STATUSTEXT"]
    assert any(t.startswith("Signing: rejected") for t in texts)
    assert not any("termination" in t.lower() or "disarmed" in t.lower() for t in texts)
    rej = [r.msg.value for r in sim.log[start["mark"]:] if r.type == "NAMED_VALUE_INT"]
    assert rej and rej[-1] == total

    # -- the same commands, signed with the key, are carried out --------------------------------------
    sim.send(kinds(gain)["PARAM_SET"][0], link="gcs")  # the detune ...
    assert sim.params["POS_X_P"] == pytest.approx(0.1 * gain)
    sim.send(M.MAVLink_param_set_message(1, 1, b"POS_X_P", gain, M.MAV_PARAM_TYPE_REAL32), link="gcs")  # ... undone
    sim.fly(0.05)
    assert [m.param_value for m in sim.replies("PARAM_VALUE", start["mark"], link="gcs")][:2] == \
        pytest.approx([0.1 * gain, gain])
    mark = sim.send(kinds(gain)["MISSION_CLEAR_ALL"][0])
    sim.fly(0.05)
    assert sim.vehicle.missions.items(0) == [] and sim.replies("MISSION_ACK", mark)[0].type == 0
    here = sim.pos
    for _ in range(10):  # an offboard takeover: setpoints, then the mode
        sim.send(kinds(gain)["SET_POSITION_TARGET"][0])
        sim.fly(0.05)
    assert sim.command(M.MAV_CMD_DO_SET_MODE, PX4_MODE, 6, 0).result == M.MAV_RESULT_ACCEPTED
    for _ in range(40):
        sim.send(kinds(gain)["SET_POSITION_TARGET"][0])
        sim.fly(0.05)
    assert sim.nav == "OFFBOARD" and math.dist(sim.pos, (1.0, 0.5, -2.5)) < 0.3 < math.dist(here, (1.0, 0.5, -2.5))
    assert sim.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == M.MAV_RESULT_ACCEPTED and sim.nav == "RTL"
    sim.send(kinds(gain)["mode change"][0])  # SET_MODE AUTO.LAND
    assert sim.nav == "LAND"
    h = sim.height()
    ack = sim.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE)
    assert ack.result == M.MAV_RESULT_ACCEPTED and not sim.armed
    sim.fly(0.5)
    assert sim.height() < h - 0.3  # it fell

    # Flight termination, on a second vehicle hovering with the key
    sim2 = make_sim("hover")
    provision(sim2)
    sim2.commander.arm_in_air()
    sim2.fly(0.5)
    mark = sim2.mark()
    assert sim2.command(M.MAV_CMD_DO_FLIGHTTERMINATION, 1).result == M.MAV_RESULT_ACCEPTED
    assert not sim2.armed and any("termination" in t for t in sim2.texts(mark))
