"""Motion capture on the companion, forwarded to PX4's EKF2 as external vision. Sans-IO.

    fwd = MocapForwarder(rate_hz=50)
    msg = fwd.on_pose(time_us, pos_ned_m, q_wxyz)     ODOMETRY to send to the flight controller, or None

What PX4 expects (docs.px4.io "Using Vision or Motion Capture Systems", mavlink_receiver's ODOMETRY
handling): ODOMETRY with frame_id MAV_FRAME_LOCAL_FRD (or LOCAL_NED), child_frame_id
MAV_FRAME_BODY_FRD, estimator_type MAV_ESTIMATOR_TYPE_MOCAP, the pose in metres and the attitude
quaternion (w, x, y, z), unknown velocities and rates as NaN, the pose variances on the diagonal
(NaN: EKF2 uses EKF2_EVP_NOISE / EKF2_EVA_NOISE), `time_usec` in the sender's clock (PX4 converts it
with its own TIMESYNC estimate of the companion), 30-50 Hz. EKF2 takes it with EKF2_EV_CTRL
(position, yaw) and EKF2_HGT_REF = vision for height.

A source that sends frames out of order or repeats a timestamp is dropped (EKF2 rejects samples
older than its last), as are non-finite poses and quaternions far from unit norm.
"""

from __future__ import annotations

import math

from mavlink_dialect import mavlink

M = mavlink
NAN = math.nan


class MocapForwarder:
    def __init__(self, rate_hz: float = 50.0, pos_var_m2: float = NAN, att_var_rad2: float = NAN):
        self.period_us = int(round(1e6 / rate_hz))
        self.pos_var, self.att_var = pos_var_m2, att_var_rad2
        self._last_sent_us: int | None = None
        self._last_seen_us: int | None = None
        self.reset_counter = 0
        self.sent = 0
        self.dropped = 0

    def on_pose(self, time_us: int, pos_ned_m, q_wxyz):
        if self._last_seen_us is not None and time_us <= self._last_seen_us:
            self.dropped += 1
            return None
        self._last_seen_us = time_us
        vals = (*pos_ned_m, *q_wxyz)
        norm = math.sqrt(sum(c * c for c in q_wxyz)) if all(math.isfinite(v) for v in vals) else NAN
        if not (abs(norm - 1.0) < 0.01):
            self.dropped += 1
            return None
        if self._last_sent_us is not None and time_us - self._last_sent_us < self.period_us:
            return None
        self._last_sent_us = time_us
        q = [c / norm for c in q_wxyz]
        cov = [NAN] * 21
        cov[0] = cov[6] = cov[11] = self.pos_var  # x, y, z on the upper-triangular diagonal
        cov[15] = cov[18] = cov[20] = self.att_var
        self.sent += 1
        return M.MAVLink_odometry_message(
            time_usec=int(time_us), frame_id=M.MAV_FRAME_LOCAL_FRD, child_frame_id=M.MAV_FRAME_BODY_FRD,
            x=float(pos_ned_m[0]), y=float(pos_ned_m[1]), z=float(pos_ned_m[2]), q=q, vx=NAN, vy=NAN, vz=NAN,
            rollspeed=NAN, pitchspeed=NAN, yawspeed=NAN, pose_covariance=cov, velocity_covariance=[NAN] * 21,
            reset_counter=self.reset_counter, estimator_type=M.MAV_ESTIMATOR_TYPE_MOCAP, quality=100)
