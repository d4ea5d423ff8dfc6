"""The one place that converts between MuJoCo's frames and MAVLink's.

MuJoCo world: x north, y west, z up; MuJoCo body: x forward, y left, z up (FLU).
MAVLink (and the whole autopilot): world NED, body FRD. The paper's world frame is MuJoCo's.

Both conversions are the same proper rotation C = Rx(pi) = diag(1, -1, -1), which is its own
inverse, so every function here works in both directions:

    v_ned = C v_world,   v_frd = C v_flu,   R_NB = C R_WB C,   q_NB = (w, x, -y, -z) of q_WB.

Quaternions are scalar-first (w, x, y, z) and rotate body vectors into the world frame.
Scalar joint angles need no conversion: the arm's joint axis is +y FLU, i.e. -y FRD.
"""

from __future__ import annotations


def vec_world_to_ned(v) -> tuple[float, float, float]:
    """MuJoCo world (north, west, up) -> NED, and body FLU -> FRD; also back (C is an involution).
    Works elementwise on arrays."""
    return (v[0], -v[1], -v[2])


vec_ned_to_world = vec_world_to_ned


def quat_world_flu_to_ned_frd(q_wxyz) -> tuple[float, float, float, float]:
    """q_WB (FLU body -> MuJoCo world) -> q_NB (FRD body -> NED), and back."""
    return (q_wxyz[0], q_wxyz[1], -q_wxyz[2], -q_wxyz[3])


quat_ned_frd_to_world_flu = quat_world_flu_to_ned_frd
