"""In-process runner (PX4 calls this SIH): the plant stepped directly, no sockets.

This is the only package, besides the tests, that imports both ``sitl`` and ``autopilot``.
"""
