"""MAVLink 2 signing on the ground links (autopilot.mavlink.signing), sans-IO with fake time: PX4's rules
for SETUP_SIGNING, the key file, the unsigned allowlist, replay protection across links and restarts,
the unsigned-link option, and how rejections are reported.

The vehicle here has no plant (no estimate: it never arms by itself); it is driven only through its
ground links, as the autopilot process drives it."""

from __future__ import annotations

import os
import stat

import pytest

from mavlink_dialect import REJECT_BAD_SIGNATURE, REJECT_REPLAY, REJECT_UNSIGNED, Codec, mavlink as M, signing_timestamp

from autopilot.mavlink.signing import (RECORD_BYTES, REJECT_TEXT_PERIOD_US, UNSIGNED_ALLOWED, KeyStore,
                                       KeyStoreError, SigningPolicy)
from autopilot.params import ParamStore
from autopilot.vehicle import Vehicle

KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))
T0 = signing_timestamp(1_750_000_000.0)  # a fake Unix clock for the signing timestamps (2025)
MINUTE = 60 * 100_000  # signing-timestamp units


def signed(sysid: int, compid: int, key: bytes, link_id: int = 0, timestamp: int = T0, check: bool = True) -> Codec:
    """A ground station's codec signing with ``key``; ``check``: it refuses unsigned frames (as the vehicle)."""
    c = Codec(sysid, compid)
    st = M.MAVLinkSigning()
    st.secret_key = key
    st.timestamp = timestamp
    c.enable_signing(st, link_id, None if check else (lambda mid: True))
    return c


class Bench:
    """A plant-less vehicle with links "api" and "gcs" and a fake clock."""

    def __init__(self, tmp_path=None, unsigned_link=None, key_file=None):
        path = key_file or (tmp_path / "state" / "mavlink" / "mavlink-signing-key.bin" if tmp_path else None)
        self.store = KeyStore(path) if path is not None else None
        self.policy = SigningPolicy(self.store, unsigned_link)
        self.vehicle = Vehicle(ParamStore("tuned"), "estimated", signing=self.policy)
        self.ground = self.vehicle.ground
        self.links = {n: self.ground.add_link(n, p) for n, p in (("api", "onboard"), ("gcs", "normal"))}
        self.now_us = 0
        self.out: dict[str, list[bytes]] = {"api": [], "gcs": []}

    def send(self, codec_or_bytes, msg=None, link: str = "gcs") -> None:
        data = codec_or_bytes if msg is None else codec_or_bytes.pack(msg)
        self.ground.receive(self.links[link], data, self.now_us)

    def poll(self, dt_us: int = 10_000) -> None:
        self.now_us += dt_us
        for lk, data in self.ground.poll(self.now_us).items():
            self.out[lk.name].append(data)

    def read(self, codec: Codec, link: str = "gcs") -> list:
        data = b"".join(self.out[link])
        self.out[link].clear()
        return codec.parse(data, final=True)

    def texts(self, link: str = "gcs") -> list[str]:
        return [m.text for m in self.read(Codec(255, 190), link) if m.get_type() == "STATUSTEXT"]


def setup_msg(key: bytes | None, timestamp: int = T0, target=(1, 1)):
    return M.MAVLink_setup_signing_message(target[0], target[1], list(key or bytes(32)), timestamp if key else 0)


def param_set(name: str, value: float):
    return M.MAVLink_param_set_message(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)


def provisioned(tmp_path, **kw) -> Bench:
    b = Bench(tmp_path, **kw)
    b.send(Codec(255, 190), setup_msg(KEY))
    assert b.policy.active
    return b


# -- no key: exactly as before ---------------------------------------------------------------------

def test_without_a_key_nothing_is_signed_and_every_frame_is_taken(tmp_path):
    # Given a vehicle whose key file does not exist (PX4: no key on the SD card)
    b = Bench(tmp_path)
    # When a stranger (system 200, no heartbeat ever) sets a parameter and the vehicle streams telemetry
    b.send(Codec(200, 1), param_set("ATT_RP_P", 4.0))
    b.poll()
    # Then the parameter changed, nothing is counted, and every frame out is unsigned
    assert b.vehicle.params["ATT_RP_P"] == pytest.approx(4.0)
    assert b.policy.rejected_total == 0 and not b.policy.active
    frames = b.out["gcs"] + b.out["api"]
    assert frames and all(not f[2] & 0x01 for f in frames)
    assert not b.links["gcs"].codec.signing and not (tmp_path / "state").exists()


# -- SETUP_SIGNING: PX4's rules ----------------------------------------------------------------------

def test_setup_signing_without_a_key_is_taken_unsigned_and_persisted_owner_only(tmp_path):
    # Given no key: When an unsigned SETUP_SIGNING arrives (PX4: accepted on any link)
    b = provisioned(tmp_path)
    b.poll()
    # Then the key is in the state folder (0600, folder 0700) with the timestamp, little-endian after it
    data = b.store.path.read_bytes()
    assert len(data) == RECORD_BYTES and data[:32] == KEY and int.from_bytes(data[32:], "little") >= T0
    assert stat.S_IMODE(os.stat(b.store.path).st_mode) == 0o600
    assert stat.S_IMODE(os.stat(b.store.path.parent).st_mode) == 0o700
    # And every frame sent since is signed with it and verifies, on both links
    owner = signed(255, 190, KEY, timestamp=T0 - MINUTE // 2)
    got = b.read(owner, "gcs")
    assert got and all(m._signed for m in got) and owner.rejected == {REJECT_UNSIGNED: 0, REJECT_BAD_SIGNATURE: 0,
                                                                      REJECT_REPLAY: 0}
    assert any("Signing: key set" in m.text for m in got if m.get_type() == "STATUSTEXT")
    assert all(f[2] & 0x01 for f in b.out["api"])


def test_with_a_key_an_unsigned_setup_signing_cannot_change_or_remove_it(tmp_path):
    b = provisioned(tmp_path)
    for msg in (setup_msg(OTHER_KEY), setup_msg(None)):
        # When a stranger sends an unsigned new key, then an unsigned blank key
        b.send(Codec(200, 1), msg)
        # Then neither gets through the signature check, and the key and its file stay
        assert b.policy.state.secret_key == KEY and b.store.load()[0] == KEY
    assert b.policy.rejected[REJECT_UNSIGNED] == 2


def test_a_blank_key_signed_with_the_current_key_removes_it(tmp_path):
    b = provisioned(tmp_path)
    owner = signed(255, 190, KEY)
    # When the owner sends the all-zero key and timestamp, signed with the key
    b.send(owner, setup_msg(None))
    b.poll()
    # Then signing is off: nothing signed any more, unsigned frames taken, the file an all-zero record (PX4)
    assert not b.policy.active and b.store.load() == (None, 0)
    assert b.store.path.read_bytes() == bytes(RECORD_BYTES)
    assert any("disabled" in t for t in b.texts())
    b.poll()
    assert all(not f[2] & 0x01 for f in b.out["gcs"])
    b.send(Codec(200, 1), param_set("ATT_RP_P", 4.5))
    assert b.vehicle.params["ATT_RP_P"] == pytest.approx(4.5)


def test_rotation_needs_the_current_key_and_then_the_old_key_is_refused(tmp_path):
    b = provisioned(tmp_path)
    # When the owner sends a new key signed with the current one
    b.send(signed(255, 190, KEY), setup_msg(OTHER_KEY, T0 + 5))
    # Then the new key is active and stored; frames with the old key are now wrongly signed
    assert b.policy.state.secret_key == OTHER_KEY and b.store.load()[0] == OTHER_KEY
    b.send(signed(255, 190, KEY, link_id=3, timestamp=T0 + 100), param_set("ATT_RP_P", 1.0))
    assert b.policy.rejected[REJECT_BAD_SIGNATURE] == 1
    b.send(signed(255, 190, OTHER_KEY, link_id=4, timestamp=T0 + 100), param_set("ATT_RP_P", 5.0))
    assert b.vehicle.params["ATT_RP_P"] == pytest.approx(5.0)


def test_setup_signing_is_refused_while_armed_and_taken_only_when_addressed_to_us(tmp_path):
    b = provisioned(tmp_path)
    owner = signed(255, 190, KEY)
    b.vehicle.core.arm()  # armed (the core only: the flight has no estimate here)
    assert b.vehicle.commander.armed
    b.send(owner, setup_msg(None))
    b.poll()
    assert b.policy.active and any("refused while armed" in t for t in b.texts())
    b.vehicle.core.disarm()
    b.send(owner, setup_msg(OTHER_KEY, target=(2, 1)))  # another system's
    b.send(owner, setup_msg(OTHER_KEY, target=(1, 154)))  # another component's (a gimbal)
    assert b.policy.state.secret_key == KEY
    b.send(owner, setup_msg(OTHER_KEY, target=(0, 0)))  # broadcast: taken
    assert b.policy.state.secret_key == OTHER_KEY


# -- the key file ------------------------------------------------------------------------------------

def test_the_key_and_its_timestamp_survive_a_restart_and_old_recorded_frames_are_refused(tmp_path):
    # Given a provisioned vehicle that took signed frames from the owner, then stopped cleanly
    b = provisioned(tmp_path)
    owner = signed(255, 190, KEY, timestamp=T0 + 10)
    recorded = owner.pack(param_set("ATT_RP_P", 6.0))
    b.send(recorded)
    assert b.vehicle.params["ATT_RP_P"] == pytest.approx(6.0)
    b.policy.checkpoint()
    stored_ts = b.store.load()[1]
    assert stored_ts >= T0 + 10
    # When the autopilot restarts from the same key file two minutes later (its clock passed in)
    again = Bench(key_file=b.store.path)
    again.policy.set_unix_time(1_750_000_000.0 + 120)
    # Then signing is active at once with that key, its timestamp not behind the stored one
    assert again.policy.active and again.policy.state.secret_key == KEY
    assert again.policy.state.timestamp >= stored_ts
    # And the recorded frame (a new stream to the restarted vehicle, but 2 minutes old) is refused
    again.vehicle.params.set("ATT_RP_P", 5.5)
    again.send(recorded)
    assert again.vehicle.params["ATT_RP_P"] == pytest.approx(5.5)
    assert again.policy.rejected[REJECT_REPLAY] == 1
    # while the owner's current frames are taken
    now = signed(255, 190, KEY, timestamp=signing_timestamp(1_750_000_000.0 + 121))
    again.send(now, param_set("ATT_RP_P", 6.5))
    assert again.vehicle.params["ATT_RP_P"] == pytest.approx(6.5)


def test_the_timestamp_is_written_back_at_least_once_a_minute(tmp_path):
    b = provisioned(tmp_path)
    first = b.store.load()[1]
    b.policy.set_unix_time(1_750_000_000.0 + 30)
    for _ in range(6100):  # 61 s of polls
        b.poll()
    assert b.store.load()[1] >= signing_timestamp(1_750_000_000.0 + 30) > first


def test_a_corrupt_key_file_is_an_error_not_an_unsigned_vehicle(tmp_path):
    path = tmp_path / "key.bin"
    path.write_bytes(b"\x01" * 33)
    with pytest.raises(KeyStoreError, match="33 bytes, expected 40"):
        SigningPolicy(KeyStore(path))


# -- what gets through with a key ----------------------------------------------------------------------

def test_px4s_allowlist_passes_unsigned_and_nothing_else(tmp_path):
    b = provisioned(tmp_path)
    stranger = Codec(200, 1)
    allowed = [M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3),
               M.MAVLink_radio_status_message(200, 180, 90, 80, 70, 0, 0),
               M.MAVLink_adsb_vehicle_message(123, 473000000, 85000000, 0, 500000, 0, 0, 0, b"TEST", 0, 1, 3, 0),
               M.MAVLink_collision_message(0, 123, 0, 0, 10.0, 5.0, 100.0)]
    assert sorted(m.get_msgId() for m in allowed) == sorted(UNSIGNED_ALLOWED) == [0, 109, 246, 247]
    received = b.links["gcs"].received
    b.now_us = 777_000
    for m in allowed:
        b.send(stranger, m)
    assert b.links["gcs"].received == received + 4 and b.policy.rejected_total == 0
    # The GCS heartbeat even feeds the data-link-loss check: a spoofed one can hold that failsafe off
    assert b.vehicle.commander.failsafes.gcs_last_us == 777_000
    for m in (M.MAVLink_param_request_list_message(1, 1), M.MAVLink_ping_message(1, 2, 0, 0),
              M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)):
        b.send(stranger, m)
    assert b.links["gcs"].received == received + 4 and b.policy.rejected[REJECT_UNSIGNED] == 3


def test_mavlink1_frames_cannot_be_signed_so_they_are_refused(tmp_path):
    b = provisioned(tmp_path)
    stranger = Codec(200, 1)
    v1 = param_set("ATT_RP_P", -5.5).pack(stranger.mav, force_mavlink1=True)
    assert v1[0] == 0xFE
    b.send(v1)
    assert b.vehicle.params["ATT_RP_P"] == pytest.approx(5.5) and b.policy.rejected[REJECT_UNSIGNED] == 1


def test_a_frame_taken_on_one_link_is_a_replay_on_the_other(tmp_path):
    b = provisioned(tmp_path)
    frame = signed(255, 190, KEY).pack(param_set("ATT_RP_P", 6.0))
    b.send(frame, link="gcs")
    b.vehicle.params.set("ATT_RP_P", 5.5)
    b.send(frame, link="api")
    b.send(frame, link="gcs")
    assert b.vehicle.params["ATT_RP_P"] == pytest.approx(5.5) and b.policy.rejected[REJECT_REPLAY] == 2
    assert b.policy.rejected_by_link == {"api": 1, "gcs": 1}


def test_a_forged_far_future_timestamp_does_not_lock_the_owner_out(tmp_path):
    # pymavlink records a stream's timestamp before it compares the signature; the codec checks first.
    b = provisioned(tmp_path)
    owner = signed(255, 190, KEY, link_id=7)
    b.send(owner, param_set("ATT_RP_P", 6.0))
    forger = signed(255, 190, OTHER_KEY, link_id=7, timestamp=T0 + 10**12)  # same stream id, wrong key
    b.send(forger, param_set("ATT_RP_P", -6.0))
    b.send(owner, param_set("ATT_RP_P", 6.5))
    assert b.vehicle.params["ATT_RP_P"] == pytest.approx(6.5)
    assert b.policy.rejected == {REJECT_UNSIGNED: 0, REJECT_BAD_SIGNATURE: 1, REJECT_REPLAY: 0}


def test_a_tampered_frame_fails_its_signature_even_with_a_correct_crc(tmp_path):
    from mavlink_dialect import _crc16

    b = provisioned(tmp_path)
    frame = bytearray(signed(255, 190, KEY).pack(param_set("ATT_RP_P", 6.0)))
    frame[13] ^= 0x80  # param_value is the payload's first field: its sign bit, 6.0 -> -6.0
    end = len(frame) - 13
    crc = _crc16(bytes(frame[1:end - 2]), M.MAVLink_param_set_message.crc_extra)
    frame[end - 2:end] = crc.to_bytes(2, "little")
    b.send(bytes(frame))
    assert b.vehicle.params["ATT_RP_P"] == pytest.approx(5.5)
    assert b.policy.rejected[REJECT_BAD_SIGNATURE] == 1 and b.links["gcs"].codec.bad_frames == 0


# -- the unsigned link ----------------------------------------------------------------------------------

def test_the_unsigned_link_takes_unsigned_frames_but_not_key_changes_and_still_signs(tmp_path):
    b = provisioned(tmp_path, unsigned_link="api")
    mavsdk = Codec(245, 190)
    b.send(mavsdk, param_set("ATT_RP_P", 4.0), link="api")
    assert b.vehicle.params["ATT_RP_P"] == pytest.approx(4.0)
    b.send(mavsdk, param_set("ATT_RP_P", 3.0), link="gcs")
    assert b.vehicle.params["ATT_RP_P"] == pytest.approx(4.0) and b.policy.rejected[REJECT_UNSIGNED] == 1
    b.send(mavsdk, setup_msg(None), link="api")
    b.poll()
    assert b.policy.active and any("unsigned SETUP_SIGNING on api refused" in t for t in b.texts())
    b.poll()
    assert b.out["api"] and all(f[2] & 0x01 for f in b.out["api"])


# -- reporting -----------------------------------------------------------------------------------------

def test_rejections_are_counted_reported_at_most_every_10_s_and_logged(tmp_path):
    b = provisioned(tmp_path)
    logged: list = []
    b.policy.on_text = lambda t, sev, text: logged.append((t, sev, text))
    stranger = Codec(200, 1)
    owner = signed(255, 190, KEY)
    texts, counters, chunks = [], [], []
    for k in range(1500):  # 15 s: one attempt every 10 ms
        b.send(stranger, param_set("ATT_RP_P", -1.0))
        b.poll()
        for m in b.read(owner):
            if m.get_type() == "STATUSTEXT":  # MAVLink 2 chunks of one long text, the last one short
                chunks.append(m.text)
                if len(m.text) < 50:
                    text = "".join(chunks)
                    chunks.clear()
                    if "rejected" in text:
                        texts.append((b.now_us, text))
            if m.get_type() == "NAMED_VALUE_INT" and m.name == "SIGN_REJ":
                counters.append(m.value)
    assert [t for t, _ in texts] == [10_000, 10_000 + REJECT_TEXT_PERIOD_US]
    assert "rejected 1 message" in texts[0][1] and "last PARAM_SET from 200/1 on gcs" in texts[0][1]
    assert "rejected 1000 messages" in texts[1][1]
    assert 14 <= len(counters) <= 16 and counters == sorted(counters) and counters[-1] >= 1400
    assert [text for _, _, text in logged if "rejected" in text] == [t for _, t in texts]
    assert b.policy.rejected[REJECT_UNSIGNED] == 1500 == b.policy.rejected_by_link["gcs"]


# -- the process shell: amv-autopilot's options, the ULog ---------------------------------------------

def test_the_unsigned_link_is_refused_on_a_non_local_address_unless_forced(capsys):
    from autopilot.main import check_unsigned_link, main, parse_binds

    # Given the default bind (0.0.0.0, as PX4 SITL: reachable from other hosts)
    rc = main(["--unsigned-link", "api", "--duration", "1"])
    err = capsys.readouterr().err
    assert rc == 2 and "--unsigned-link api: that link listens on 0.0.0.0, reachable from other hosts" in err
    assert "--bind api=127.0.0.1" in err and "--force-unsigned-link" in err
    # Bound to loopback it is allowed, as it is forced; a link that does not exist is an error
    binds = parse_binds(["api=127.0.0.1"])
    assert binds == {"api": "127.0.0.1", "gcs": "0.0.0.0", "onboard": "0.0.0.0"}
    check_unsigned_link("api", binds, force=False)
    check_unsigned_link("gcs", parse_binds([]), force=True)
    for argv, text in ((["--unsigned-link", "telem2"], "--unsigned-link 'telem2': unknown ground link"),
                       (["--bind", "telem2=127.0.0.1"], "unknown ground link 'telem2'"),
                       (["--force-unsigned-link"], "--force-unsigned-link needs --unsigned-link")):
        assert main(argv + ["--duration", "1"]) == 2 and text in capsys.readouterr().err


def test_a_corrupt_vehicle_key_file_stops_the_autopilot_with_one_line(tmp_path, capsys):
    from autopilot.main import main

    bad = tmp_path / "mavlink-signing-key.bin"
    bad.write_bytes(bytes(12))
    assert main(["--signing-key-file", str(bad), "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "has 12 bytes, expected 40" in err and "delete it to disable signing" in err


def test_signing_texts_go_into_the_flights_ulog_as_logged_messages(tmp_path):
    pyulog = pytest.importorskip("pyulog")
    from autopilot.core import FlightCore
    from autopilot.ulog import FlightLogger

    params = ParamStore("tuned")
    core = FlightCore(params, "estimated")
    log = FlightLogger(tmp_path, core, params)
    policy = SigningPolicy()
    policy.on_text = log.message
    policy.rejected[REJECT_UNSIGNED] = 3
    policy.poll(1_000)  # disarmed: no log is open, nothing written
    core.arm()
    log.after_step(2_000_000, type("Out", (), {"rotor_cmd": (0.0,) * 4, "joint_tau_nm": (0.0, 0.0)})())
    policy.rejected[REJECT_UNSIGNED] = 5
    policy.poll(20_000_000)
    log.close()
    msgs = pyulog.ULog(str(log.files[0])).logged_messages
    assert [(m.timestamp, m.log_level_str(), m.message) for m in msgs] == [
        (20_000_000, "WARNING", "Signing: rejected 2 messages (total 5 unsigned, 0 bad signature, 0 replayed)")]
