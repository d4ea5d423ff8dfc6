"""MAVSDK 4.x against a running vehicle's API link, in its own process (MAVSDK's C++ objects must
not be torn down by the test process's garbage collector):

    python services_mavsdk_driver.py PORT OUT_DIR LOG_NAME

Steps: telemetry.set_rate_imu(200) and 40 HIGHRES_IMU timestamps; log_files.get_entries and
download of the first log; ftp.list_directory("/log") and a burst download of LOG_NAME; with
SYS_FAILURE_EN set to 1 first (as failure_injection.py does), GPS off, an airspeed failure (the
vehicle has no airspeed sensor) and GPS ok. Everything observed goes to OUT_DIR/mavsdk.json.
"""

from __future__ import annotations

import asyncio
import json
import sys
from pathlib import Path

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.failure import FailureAsync, FailureError, FailureType, FailureUnit
from mavsdk.asyncio.plugins.ftp import FtpAsync
from mavsdk.asyncio.plugins.log_files import LogFilesAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync


async def run(port: int, out: Path, log_name: str) -> dict:
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await mavsdk.add_any_connection(f"udpin://0.0.0.0:{port}")
    system = await mavsdk.first_autopilot(30)
    if system is None:
        return {"error": "no vehicle"}
    res: dict = {}
    telemetry = TelemetryAsync(system)
    await telemetry.set_rate_imu(200.0)
    stamps = []
    async for imu in telemetry.subscribe_imu():
        stamps.append(imu.timestamp_us)
        if len(stamps) == 41:
            break
    res["imu_timestamps_us"] = stamps
    logs = LogFilesAsync(system)
    entries = await logs.get_entries()
    res["log_entries"] = [(e.id, e.size_bytes) for e in entries]
    async for _ in logs.download_log_file(entries[0], str(out / "log_files.ulg")):
        pass
    ftp = FtpAsync(system)
    listing = await ftp.list_directory("/log")
    res["ftp_listing"] = [(e.name, e.size_bytes) for e in listing.entries]
    (out / "ftp").mkdir(exist_ok=True)
    async for _ in ftp.download(f"/log/{log_name}", str(out / "ftp"), True):
        pass
    await ParamAsync(system).set_param_int("SYS_FAILURE_EN", 1)
    failure = FailureAsync(system)
    await failure.inject(FailureUnit.SENSOR_GPS, FailureType.OFF, 0)
    try:
        await failure.inject(FailureUnit.SENSOR_AIRSPEED, FailureType.OFF, 0)
        res["airspeed"] = "SUCCESS"
    except FailureError as e:
        res["airspeed"] = e.result.name
    await failure.inject(FailureUnit.SENSOR_GPS, FailureType.OK, 0)
    res["gps_off_ok"] = True
    return res


def main() -> int:
    port, out, log_name = int(sys.argv[1]), Path(sys.argv[2]), sys.argv[3]
    out.mkdir(parents=True, exist_ok=True)
    res = asyncio.run(asyncio.wait_for(run(port, out, log_name), 100))
    (out / "mavsdk.json").write_text(json.dumps(res))
    return 0 if "error" not in res else 1


if __name__ == "__main__":
    sys.exit(main())
