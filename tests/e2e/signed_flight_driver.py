"""A signed flight against the real stack, run by the launcher:

    amv-sitl --instance I --lockstep-max --signing KEY --unsigned-link api --run "python signed_flight_driver.py OUT I"

The launcher gives this script AMV_GCS_KEY_FILE=KEY. In order: `amv-gcs signing status` on the GCS link
(UDP 14550); then `amv-gcs log record` on the GCS link for the rest of the flight; MAVSDK's
missions/takeoff_and_land.py on the API link (unsigned: MAVSDK cannot sign); and all the while a
stranger (system 200, unsigned, never a heartbeat) sends forced disarms, flight terminations, LAND and
a gain flip to the vehicle's GCS link port 20 times a second. Every step's output goes to
OUT/steps.json; the exit code is the flight's.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from mavlink_dialect import Codec, mavlink as M  # noqa: E402

NAN = float("nan")


def attack(sysid: int, port: int, stop: threading.Event, sent: list[int]) -> None:
    stranger = Codec(200, 1)
    frames = [M.MAVLink_command_long_message(sysid, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, *[NAN] * 5),
              M.MAVLink_command_long_message(sysid, 1, M.MAV_CMD_DO_FLIGHTTERMINATION, 0, 1, *[NAN] * 6),
              M.MAVLink_command_long_message(sysid, 1, M.MAV_CMD_NAV_LAND, 0, *[NAN] * 7),
              M.MAVLink_param_set_message(sysid, 1, b"ATT_RP_P", 0.0, M.MAV_PARAM_TYPE_REAL32)]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        while not stop.wait(0.05):
            for m in frames:
                s.sendto(stranger.pack(m), ("127.0.0.1", port))
                sent[0] += 1


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("out", type=Path)
    ap.add_argument("instance", type=int)
    args = ap.parse_args()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    sysid = args.instance + 1
    gcs = [sys.executable, "-m", "gcs.cli", "--sysid", str(sysid), "--timeout", "20",
           "--connect", "udpin:0.0.0.0:14550"]
    assert os.environ.get("AMV_GCS_KEY_FILE"), "the launcher gives the key file"
    steps: list[dict] = []

    def step(name: str, p: subprocess.CompletedProcess) -> None:
        steps.append({"name": name, "rc": p.returncode, "stdout": p.stdout, "stderr": p.stderr})
        print(f"driver: {name}: rc {p.returncode}: {p.stdout.strip()} {p.stderr.strip()[-500:]}", flush=True)

    step("signing status", subprocess.run([*gcs, "signing", "status"], cwd=REPO, capture_output=True, text=True,
                                          timeout=60))
    rec_err = open(out / "record.stderr", "w+")
    recorder = subprocess.Popen([*gcs, "log", "record", str(out / "flight.tlog"), "--rate", "0"], cwd=REPO,
                                stdout=subprocess.PIPE, stderr=rec_err, text=True)
    deadline = time.monotonic() + 30
    while "recording vehicle" not in (out / "record.stderr").read_text() and time.monotonic() < deadline:
        time.sleep(0.05)
    stop, sent = threading.Event(), [0]
    attacker = threading.Thread(target=attack, args=(sysid, 18570 + args.instance, stop, sent), daemon=True)
    attacker.start()
    flight = subprocess.run([sys.executable, str(REPO / "missions" / "takeoff_and_land.py"), "--connect",
                             f"udpin://0.0.0.0:{14540 + args.instance}"], cwd=REPO, capture_output=True, text=True,
                            timeout=150)
    stop.set()
    attacker.join(2)
    step("takeoff_and_land (MAVSDK, unsigned API link)", flight)
    time.sleep(1.2)  # the vehicle's next SIGN_REJ report reaches the recorder
    recorder.send_signal(signal.SIGINT)
    try:
        so, _ = recorder.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        recorder.kill()
        so, _ = recorder.communicate()
    rec_err.seek(0)
    steps.append({"name": "log record", "rc": recorder.returncode, "stdout": so, "stderr": rec_err.read()})
    steps.append({"name": "attack", "sent": sent[0]})
    (out / "steps.json").write_text(json.dumps(steps, indent=1))
    return flight.returncode


if __name__ == "__main__":
    sys.exit(main())
