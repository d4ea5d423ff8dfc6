"""The plant: a MuJoCo AscTec Pelican with a 2-DOF arm, its actuators and sensors.

Nothing in this package imports ``autopilot``; the two share only MAVLink and the dialect.
"""
