"""Runs the plant and the autopilot together.

- in one process, the plant stepped directly with no sockets (`amv-sim`; PX4 calls this SIH), for
  tests, batch runs and gain sweeps;
- as two processes on the PX4 simulator MAVLink API (`amv-sitl`, like `make px4_sitl`).

This is the only package, besides the tests, that imports both ``sitl`` and ``autopilot``.
"""
