"""`amv-sitl --signing KEY --unsigned-link api` end to end: both ends provisioned by the launcher, MAVSDK
flies takeoff_and_land over the unsigned API link while an unsigned stranger floods the GCS link with
forced disarms, terminations, LAND and a gain flip (all refused), and the signed tlog that `amv-gcs log
record` kept of the GCS link verifies with pymavlink (tests/e2e/signed_flight_driver.py)."""

from __future__ import annotations

import json
import os
import shlex
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gcs.keys import key_id, load_key
from gcs.tlog import read_tlog

REPO = Path(__file__).resolve().parents[2]

pytestmark = [pytest.mark.e2e, pytest.mark.slow, pytest.mark.timeout(240)]


def test_signed_flight_with_the_unsigned_api_link(free_instance, record_flight_time, tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("0.0.0.0", 14550))
        except OSError:
            pytest.skip("the GCS port 14550 is busy (another ground station running?)")
    instance = free_instance()
    key = tmp_path / "ground" / "signing.key"  # created by the launcher
    out = tmp_path / "run"
    driver = " ".join(shlex.quote(a) for a in (sys.executable, str(REPO / "tests" / "e2e" / "signed_flight_driver.py"),
                                               str(out), str(instance)))
    env = dict(os.environ, XDG_STATE_HOME=str(tmp_path / "state"))
    env.pop("AMV_GCS_KEY_FILE", None)
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "sim.launcher", "--instance", str(instance), "--lockstep-max",
                        "--signing", str(key), "--unsigned-link", "api", "--run", driver], cwd=REPO, env=env,
                       capture_output=True, text=True, timeout=200)
    record_flight_time("signed takeoff_and_land", time.perf_counter() - t0, instance)
    tail = f"exit {p.returncode}\n{p.stdout[-4000:]}\n{p.stderr[-3000:]}"
    assert p.returncode == 0, tail
    k = load_key(key)
    assert f"signing with key id {key_id(k)} (created {key})" in p.stdout, tail
    assert "MAVLink signing active on every ground link" in p.stdout, tail
    assert "warning: the api link accepts UNSIGNED frames even with a key" in p.stdout, tail
    assert k.hex() not in p.stdout + p.stderr
    steps = {s["name"]: s for s in json.loads((out / "steps.json").read_text())}
    assert steps["signing status"]["stdout"].startswith(f"vehicle {instance + 1}: signing on, with this key"), tail
    assert "landed and disarmed: OK" in steps["takeoff_and_land (MAVSDK, unsigned API link)"]["stdout"], tail
    assert steps["attack"]["sent"] > 100
    # The tlog: the vehicle's frames, all signed (the recorder took them only verified); its rejection
    # counter grew. (Other vehicles on this machine also send to UDP 14550: only their HEARTBEATs, which
    # are on PX4's unsigned allowlist, got into the log.)
    sysid = instance + 1
    recs = list(read_tlog(out / "flight.tlog"))
    got = [r.msg for r in recs if not r.sent and r.msg.get_srcSystem() == sysid]
    others = [r.msg for r in recs if not r.sent and r.msg.get_srcSystem() != sysid]
    assert len(got) > 200 and all(m._header.incompat_flags & 1 for m in got)
    assert all(m.get_type() == "HEARTBEAT" for m in others)
    rej = [m.value for m in got if m.get_type() == "NAMED_VALUE_INT" and m.name == "SIGN_REJ"]
    assert rej and rej[-1] >= steps["attack"]["sent"] - 8, (rej[-3:], steps["attack"])  # the last burst in flight
    texts = [m.text for m in got if m.get_type() == "STATUSTEXT"]
    assert any(t.startswith("Signing: rejected") for t in texts)
    assert not any("termination" in t.lower() for t in texts)
    # The flight's ULog has the rejections as logged messages (PX4 logs its mavlink_log texts so)
    from pyulog import ULog

    ulogs = sorted((tmp_path / "state" / "amv" / "logs").glob("*.ulg"))
    assert ulogs, tail
    logged = [m.message for u in ulogs for m in ULog(str(u)).logged_messages]
    assert any(t.startswith("Signing: rejected") for t in logged), logged
    # ... and pymavlink's own check passes every frame of the tlog
    v = subprocess.run([sys.executable, str(REPO / "tests" / "gcs" / "pymavlink_peer.py"), "tlog",
                        str(out / "flight.tlog"), "--key", k.hex()], capture_output=True, text=True, timeout=60)
    r = json.loads(v.stdout)
    print(f"\nattack: {steps['attack']['sent']} unsigned frames sent, vehicle SIGN_REJ {rej[-1]}; tlog: "
          f"{len(recs)} records, pymavlink: {r['goodsig']} good signatures, {r['badsig']} bad; by system "
          f"{r['by_system']}")
    assert r["messages"] == len(recs) and r["badsig"] == 0 and r["bad_data"] == 0
    assert r["by_system"][str(sysid)] == {"verified": len(got), "unverified": 0}
    assert r["by_system"]["255"] == {"verified": sum(r.sent for r in recs), "unverified": 0}
