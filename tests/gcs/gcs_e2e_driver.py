"""End-to-end flight with `amv-gcs` only, run by the launcher against the real stack:

    python -m sim.launcher --instance 8 --lockstep-max --run "python tests/gcs/gcs_e2e_driver.py OUT --sysid 9"

`log record` runs in the background on the vehicle's API link (UDP 14540+I) for the whole flight,
while `arm`, `takeoff --wait`, `ee goto ... --wait`, `land --wait` go over the GCS link (UDP 14550),
each as its own `python -m gcs.cli` process, as a user would type them. Every step's command line,
exit code and output go to OUT/steps.json; the exit code is 0 only if every step succeeded.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
EE_TARGET = ("0.77587", "-0.5", "-1.3816")  # the paper's target, NED


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("out", type=Path)
    ap.add_argument("--sysid", type=int, default=9)
    ap.add_argument("--gcs-port", type=int, default=14550)
    ap.add_argument("--api-port", type=int, default=None, help="default 14540 + sysid - 1")
    args = ap.parse_args()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    api_port = args.api_port or 14540 + args.sysid - 1
    gcs = [sys.executable, "-m", "gcs.cli", "--sysid", str(args.sysid), "--timeout", "20"]
    steps: list[dict] = []

    def run(name: str, *cli: str, timeout_s: float = 150.0) -> bool:
        argv = [*gcs, "--connect", f"udpin:0.0.0.0:{args.gcs_port}", *cli]
        t0 = time.monotonic()
        try:
            p = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=timeout_s)
            rc, so, se = p.returncode, p.stdout, p.stderr
        except subprocess.TimeoutExpired as e:
            rc, so, se = -1, e.stdout or "", (e.stderr or "") + f"\n(driver: timed out after {timeout_s} s)"
        steps.append({"name": name, "argv": argv[1:], "rc": rc, "stdout": so, "stderr": se,
                      "wall_s": round(time.monotonic() - t0, 2)})
        print(f"driver: {name}: rc {rc}: {so.strip()} {se.strip()}", flush=True)
        return rc == 0

    tlog = out / "flight.tlog"
    rec_err = open(out / "record.stderr", "w+")
    rec_out = open(out / "record.stdout", "w+")
    recorder = subprocess.Popen([*gcs, "--connect", f"udpin:0.0.0.0:{api_port}", "log", "record", str(tlog)],
                                cwd=REPO, stdout=rec_out, stderr=rec_err, text=True)
    ok = True
    try:
        deadline = time.monotonic() + 30
        while "recording vehicle" not in (out / "record.stderr").read_text():
            if recorder.poll() is not None or time.monotonic() > deadline:
                ok = False
                break
            time.sleep(0.05)
        ok = ok and run("arm", "arm", "--wait-ready", "30")
        ok = ok and run("takeoff", "takeoff", "--wait")
        ok = ok and run("ee goto", "ee", "goto", *EE_TARGET, "--yaw", "0", "--pitch", "0",
                        "--accept", "0.002", "--hold", "15", "--wait")
        ok = ok and run("land", "land", "--wait")
    finally:
        if recorder.poll() is None:
            recorder.send_signal(signal.SIGINT)
        try:
            recorder.wait(20)
        except subprocess.TimeoutExpired:
            recorder.kill()
            recorder.wait()
        rec_out.seek(0)
        rec_err.seek(0)
        steps.append({"name": "log record", "argv": recorder.args[1:], "rc": recorder.returncode,
                      "stdout": rec_out.read(), "stderr": rec_err.read()})
        rec_out.close()
        rec_err.close()
        (out / "steps.json").write_text(json.dumps(steps, indent=2) + "\n")
    ok = ok and recorder.returncode == 0
    print(f"driver: {'OK' if ok else 'FAILED'}", flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
