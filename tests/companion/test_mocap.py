"""Motion capture forwarded as PX4's EKF2 reads external vision (companion.mocap)."""

from __future__ import annotations

import math

from mavlink_dialect import Codec, mavlink as M
from pymavlink.dialects.v20 import common

from companion.mocap import MocapForwarder


def test_odometry_as_ekf2_expects_it_at_the_chosen_rate():
    fwd = MocapForwarder(rate_hz=50)
    out = [fwd.on_pose(t, (1.0, -2.0, -1.5), (1.0, 0.0, 0.0, 0.0)) for t in range(0, 1_000_000, 5000)]  # 200 Hz in
    sent = [m for m in out if m is not None]
    assert len(sent) == 50
    m = sent[0]
    assert (m.frame_id, m.child_frame_id, m.estimator_type) == (M.MAV_FRAME_LOCAL_FRD, M.MAV_FRAME_BODY_FRD,
                                                                M.MAV_ESTIMATOR_TYPE_MOCAP)
    assert (m.x, m.y, m.z) == (1.0, -2.0, -1.5) and list(m.q) == [1.0, 0.0, 0.0, 0.0]
    assert math.isnan(m.vx) and math.isnan(m.pose_covariance[0]), "unknown: EKF2 uses its own noise parameters"
    frame = Codec(1, 191).pack(m)
    parsed = common.MAVLink(None).parse_buffer(frame)
    assert parsed and parsed[0].get_type() == "ODOMETRY", "common.xml only"


def test_out_of_order_and_invalid_poses_are_dropped():
    fwd = MocapForwarder(rate_hz=1000)
    assert fwd.on_pose(10_000, (0, 0, 0), (1, 0, 0, 0)) is not None
    assert fwd.on_pose(9_000, (0, 0, 0), (1, 0, 0, 0)) is None, "older than the last"
    assert fwd.on_pose(12_000, (math.nan, 0, 0), (1, 0, 0, 0)) is None
    assert fwd.on_pose(13_000, (0, 0, 0), (0.5, 0, 0, 0)) is None, "not a rotation"
    m = fwd.on_pose(14_000, (0, 0, 0), (0.7072, 0, 0, 0.7072))
    assert abs(sum(c * c for c in m.q) - 1.0) < 1e-6
    assert fwd.dropped == 3
