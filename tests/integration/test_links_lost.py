"""The plant killed mid-flight and started again, against the autopilot process and a pymavlink
ground station on its API link (both processes in lockstep, as amv-sitl runs them).

Checked from what the ground station sees: while there is no plant the heartbeat goes on on the
wall clock, MAV_STATE_CRITICAL, within 1.5 s of the last one, with a STATUSTEXT saying why; when a
plant (on the ground, its clock from the start) connects again the autopilot re-initialises:
disarmed, a new estimate, no attitude failure, arming possible again.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ground_station import ARMED, Gcs
from mavlink_dialect import mavlink as M
from test_lockstep_across_processes import free_instance, stop

pytestmark = pytest.mark.timeout(120)
REPO = Path(__file__).resolve().parents[2]


def test_plant_killed_mid_flight_then_restarted(tmp_path):
    inst = free_instance()
    procs: list[subprocess.Popen] = []

    def start(name: str, *argv: str) -> subprocess.Popen:
        out = open(tmp_path / f"{name}.out", "w")
        p = subprocess.Popen([sys.executable, "-m", *argv], cwd=REPO, stdout=out, stderr=subprocess.STDOUT)
        procs.append(p)
        return p

    plant_argv = ("sitl.main", "--instance", str(inst), "--lockstep-max", "--preset", "realistic",
                  "--keyframe", "ground")
    gcs = Gcs(inst)
    gcs.heartbeats = False  # a vehicle with no ground-station heartbeat: no data-link failsafe to mix in

    def texts() -> list[str]:
        return [t for _, t in gcs.texts]

    try:
        plant = start("plant1", *plant_argv)
        time.sleep(0.5)
        ap = start("autopilot", "autopilot.main", "--instance", str(inst), "--gains", "tuned")
        # Given the vehicle flying (armed, taken off to 2 m)
        gcs.until(lambda: "LOCAL_POSITION_NED" in gcs.last, 60, "a position estimate")
        gcs.until(lambda: gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED, 30, "arming")
        assert gcs.command(M.MAV_CMD_NAV_TAKEOFF) == M.MAV_RESULT_ACCEPTED
        gcs.until(lambda: gcs.last["LOCAL_POSITION_NED"].z < -1.5, 60, "the climb")
        # When the plant dies
        plant.send_signal(signal.SIGKILL)
        plant.wait(10)
        killed = time.monotonic()
        gcs.until(lambda: gcs.beats[-1][0] > killed + 3.0, 10, "3 s of heartbeats after the kill")
        # Then the heartbeat goes on, CRITICAL, never more than 1.5 s apart, saying why
        before = [t for t, m in gcs.beats if m.system_status != M.MAV_STATE_CRITICAL and t <= killed]
        critical = [t for t, m in gcs.beats if m.system_status == M.MAV_STATE_CRITICAL]
        assert critical and all(m.system_status == M.MAV_STATE_CRITICAL for t, m in gcs.beats if t > critical[0])
        gaps = [b - a for a, b in zip([before[-1], *critical], critical)]
        print(f"\nlast normal heartbeat {killed - before[-1]:.2f} s before the kill, first CRITICAL one "
              f"{critical[0] - killed:.2f} s after it; largest gap {max(gaps):.2f} s; {len(critical)} CRITICAL in 3 s")
        assert max(gaps) <= 1.5 and len(critical) >= 3
        assert any(t.startswith("Sensor data lost") for t in texts()), texts()
        assert ap.poll() is None, "the autopilot died with its plant"
        # When a plant is started again (on the ground, with its own clock)
        start("plant2", *plant_argv)
        gcs.until(lambda: any("re-initialised" in t for t in texts()), 30, "the re-initialisation")
        gcs.until(lambda: gcs.beats[-1][1].system_status == M.MAV_STATE_STANDBY, 30, "STANDBY")
        # Then it starts again disarmed, with a new estimate on the ground, no attitude failure, and arms
        assert not gcs.beats[-1][1].base_mode & ARMED
        gcs.until(lambda: abs(gcs.last["LOCAL_POSITION_NED"].z) < 0.3, 30, "the estimate on the ground")
        assert not any("Attitude failure" in t for t in texts()), texts()
        gcs.until(lambda: gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED, 30, "arming again")
        assert ap.poll() is None
    finally:
        gcs.conn.close()
        for p in procs:
            stop(p, timeout_s=5)
    log = (tmp_path / "autopilot.out").read_text()
    assert "Traceback" not in log and "contained an exception" not in log, log[-3000:]
