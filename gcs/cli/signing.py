"""`amv-gcs signing`: MAVLink 2 message signing on the vehicle (SETUP_SIGNING, as PX4 takes it).

    amv-gcs --key-file K signing setup                   install K's key (K is created, 0600, if missing)
    amv-gcs --key-file K signing setup --new-key-file N  rotate: install N's key, signed with K's
    amv-gcs --key-file K signing remove                  a blank key signed with K's: signing off
    amv-gcs [--key-file K] signing status                does the vehicle sign, with this key? its rejections

PX4 takes SETUP_SIGNING unsigned only while it has no key; a change needs the current key, and none
is taken while armed. SETUP_SIGNING has no acknowledgement: a change counts as done once the vehicle's
own frames are signed with the new key (or, after `remove`, unsigned), which is waited for (3 s,
sending it up to 3 times). The key travels in plaintext once: provision over a trusted link.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from clitools import fail
from mavlink_dialect import signing_timestamp

from gcs.cli.common import PROG, M, VehicleFailure, _opts, note, say, signing_key, vehicle
from gcs.keys import KeyFileError, key_id, load_key, load_or_create
from gcs.protocol import AUTOPILOT_COMPID, statustext_of
from gcs.session import Session
from gcs.state import signing_text

signing_app = typer.Typer(help="MAVLink 2 message signing: install, rotate or remove the vehicle's key.")
CONFIRM_S = 3.0
SENDS = 3


def _key_file_needed(what: str) -> Path:
    if _opts.key_file is None:
        fail(f"signing {what} needs --key-file (or AMV_GCS_KEY_FILE)")
    return _opts.key_file


def _load_or_create(path: Path) -> bytes:
    try:
        key, created = load_or_create(path)
    except KeyFileError as e:
        fail(str(e))
    if created:
        note(f"{PROG}: created a new signing key in {path} (mode 0600, key id {key_id(key)})")
    return key


def _not_armed(s: Session) -> None:
    if s.state.armed:
        raise VehicleFailure(f"vehicle {s.sysid} is armed: PX4 refuses signing changes while armed "
                             "(land and disarm first)")


def _change(s: Session, new_key: bytes | None, sign_with: bytes | None) -> None:
    """Send SETUP_SIGNING(new_key or blank) signed with ``sign_with`` until the vehicle's frames show it took
    the change; raise VehicleFailure otherwise."""
    blank = new_key is None
    msg = M.MAVLink_setup_signing_message(s.sysid, AUTOPILOT_COMPID, list(new_key or bytes(32)),
                                          0 if blank else signing_timestamp(time.time()))
    end = s.clock() + CONFIRM_S
    sent, next_send = 0, 0.0
    refusal = None
    while s.clock() < end:
        if sent < SENDS and s.clock() >= next_send:
            s.use_key(sign_with)
            s.send(msg)
            s.use_key(new_key)  # what the vehicle's answers are checked with from now on
            sent += 1
            next_send = s.clock() + CONFIRM_S / SENDS
        for m in s.pump(0.1):
            if m.get_type() == "STATUSTEXT":
                text = statustext_of(m)
                if text.startswith("Signing:") and ("refused" in text or "not changed" in text):
                    refusal = text
                continue
            signed = bool(m._header.incompat_flags & 0x01)
            if (blank and not signed) or (not blank and getattr(m, "_signed", False)):
                return
        if refusal is not None:
            raise VehicleFailure(f"vehicle {s.sysid} refused: {refusal.removeprefix('Signing: ')}")
    if blank:
        raise VehicleFailure(f"vehicle {s.sysid} still signs after {CONFIRM_S:g} s: the --key-file key is not its "
                             "key (or it is armed)")
    raise VehicleFailure(f"vehicle {s.sysid} did not take the key within {CONFIRM_S:g} s: it has another key "
                         "(rotate with --key-file set to the current one, or delete the vehicle's key file)")


@signing_app.command("setup")
def signing_setup(
    new_key_file: Annotated[Path | None, typer.Option(help="Rotate to this key (created if missing), signing "
                                                           "the change with the --key-file key.")] = None,
) -> None:
    """Install the --key-file key on the vehicle (created if the file does not exist), or rotate to another."""
    path = _key_file_needed("setup")
    if new_key_file is not None:
        try:
            current = load_key(path)
        except KeyFileError as e:
            fail(str(e))
        new = _load_or_create(new_key_file)
        if new == current:
            fail(f"--new-key-file {new_key_file} holds the same key as --key-file {path}")
        where = new_key_file
    else:
        new = _load_or_create(path)
        current, where = new, path  # signed with it: a vehicle without a key takes any frame
    with vehicle(key=current, strict=False) as s:
        _not_armed(s)
        _change(s, new, current)
        say(f"vehicle {s.sysid}: signing on, key id {key_id(new)} ({where}); unsigned commands are now refused")


@signing_app.command("remove")
def signing_remove() -> None:
    """Remove the vehicle's key (a blank SETUP_SIGNING signed with the --key-file key): signing off."""
    _key_file_needed("remove")
    key = signing_key()
    with vehicle(key=key, strict=False) as s:
        _not_armed(s)
        _change(s, None, key)
        say(f"vehicle {s.sysid}: signing off; it accepts unsigned commands from anyone again")


@signing_app.command("status")
def signing_status(
    listen: Annotated[float, typer.Option(help="Listen at most this many seconds (the vehicle reports its "
                                               "rejection count at 1 Hz).")] = 2.0,
) -> None:
    """Whether the vehicle signs, whether with the --key-file key, and how many frames it rejected."""
    if not (listen > 0):
        fail(f"--listen must be positive, got {listen:g}")
    key = signing_key()
    with vehicle(key=key, strict=False) as s:
        st = s.state
        start = s.clock()
        while s.clock() < start + listen:
            if st.signed_frames and st.sign_rejected is not None:
                break  # a signing vehicle's counter arrived
            if not st.signed_frames and st.unsigned_frames >= 2:
                break  # unsigned frames only (a signing vehicle signs every one): it does not sign
            s.pump(min(0.1, start + listen - s.clock()))
        say(f"vehicle {s.sysid}: signing {signing_text(st, key is not None)}")
        if key is not None:
            say(f"key file: {_opts.key_file} (key id {key_id(key)})")
        if st.sign_rejected is not None:
            say(f"rejected by the vehicle: {st.sign_rejected} frames")
        texts = [t for _, _, t in st.statustexts if t.startswith("Signing:")]
        if texts:
            say(f"last: {texts[-1]}")
        if key is not None and st.signed_frames and not st.verified_frames:
            raise VehicleFailure(f"vehicle {s.sysid} signs with another key than {_opts.key_file}")
