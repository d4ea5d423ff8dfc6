"""End-to-end tests against the real stack (`amv-sitl --lockstep-max`: plant + autopilot as two
processes, MAVSDK / pymavlink on the ground links). Marked `e2e`; each flight gets its own vehicle
instance from 5..9 whose ports are free."""

from __future__ import annotations

import socket

import pytest

INSTANCES = (5, 6, 7, 8, 9)
_used: set[int] = set()


def pytest_configure(config):
    config.addinivalue_line("markers", "e2e: flights against amv-sitl --lockstep-max (subprocesses, ~10 s each)")


def port_free(kind: int, port: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        if kind == socket.SOCK_STREAM:  # as the launcher checks (TIME_WAIT of a previous run is fine)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("0.0.0.0", port))
            return True
        except OSError:
            return False


def instance_ports(i: int) -> list[tuple[int, int]]:
    """The plant's TCP port and the autopilot's, the companion's and MAVSDK's UDP ports of instance i."""
    return [(socket.SOCK_STREAM, 4560 + i), (socket.SOCK_DGRAM, 14580 + i), (socket.SOCK_DGRAM, 18570 + i),
            (socket.SOCK_DGRAM, 14540 + i), (socket.SOCK_DGRAM, 14280 + i), (socket.SOCK_DGRAM, 14030 + i)]


def instance_free(i: int) -> bool:
    return all(port_free(k, p) for k, p in instance_ports(i))


def pick_instance() -> int:
    """A vehicle instance whose ports are free, a different one for every flight of the session
    (falls back to reusing one when all five were taken once)."""
    for i in [i for i in INSTANCES if i not in _used] + [i for i in INSTANCES if i in _used]:
        if instance_free(i):
            _used.add(i)
            return i
    pytest.skip(f"no free instance among {INSTANCES}: ports busy (another simulator running?)")


@pytest.fixture(scope="session")
def instance_picker():
    return pick_instance


@pytest.fixture
def free_instance(instance_picker):
    return instance_picker


# -- wall-clock times of the flights, printed at the end of the run -------------------------------------------

_timings: list[tuple[str, float, int]] = []


@pytest.fixture
def record_flight_time():
    def record(name: str, seconds: float, instance: int) -> None:
        _timings.append((name, seconds, instance))

    return record


def pytest_terminal_summary(terminalreporter):
    if _timings:
        terminalreporter.section("e2e flight times (wall clock, amv-sitl --lockstep-max)")
        for name, seconds, instance in _timings:
            terminalreporter.line(f"{name:32s} {seconds:6.1f} s  (instance {instance})")


# -- the onboard flight log, judged as issue 8 asks: tilt, rotor saturation -----------------------------------

@pytest.fixture
def judge_log():
    return flight_log_summary


def flight_log_summary(ulg_path) -> dict:
    """From an autopilot ULog (50 Hz): the largest tilt of the estimated attitude while armed (deg),
    the longest run of samples with a rotor command at 0 or 1 (s), and the nav_state sequence."""
    import numpy as np
    from pyulog import ULog

    u = ULog(str(ulg_path), ["vehicle_attitude", "actuator_motors", "vehicle_status"])
    q = u.get_dataset("vehicle_attitude").data
    cos_tilt = 1.0 - 2.0 * (q["q[1]"] ** 2 + q["q[2]"] ** 2)
    max_tilt = float(np.degrees(np.arccos(np.clip(cos_tilt.min(), -1.0, 1.0))))
    m = u.get_dataset("actuator_motors").data
    c = np.column_stack([m[f"control[{i}]"] for i in range(4)])
    sat = (c.max(axis=1) >= 0.999) | (c.min(axis=1) <= 0.001)
    t = m["timestamp"] * 1e-6
    longest, start = 0.0, None
    for ti, s in zip(t, sat):
        if s and start is None:
            start = ti
        elif not s and start is not None:
            longest, start = max(longest, ti - start), None
    if start is not None:
        longest = max(longest, t[-1] - start)
    nav = u.get_dataset("vehicle_status").data["nav_state"]
    states = [int(nav[0])] + [int(b) for a, b in zip(nav[:-1], nav[1:]) if a != b]
    return {"max_tilt_deg": max_tilt, "saturated_s": float(longest), "nav_states": states,
            "duration_s": float(t[-1] - t[0])}
