"""The SPEC 7 distance between two points of the errors' point sets, and the margin of the exact
searches for their largest (:mod:`envs.core.metrics`, :mod:`envs.core.spread_search`): a body's
attitude as a unit quaternion, the sign fold of two quaternions, and the distance itself
(Euclidean for positions, the rotation angle for attitudes)."""
from __future__ import annotations

import math

from numba import njit

from . import LEAF

# Relative margin of the exact searches, far above rounding (~1e-15) and far below any gap that
# matters: a pair is evaluated exactly when its key is within _EVAL of the best key so far.
_EVAL = 1e-10


@njit(**LEAF)
def _quat(R, q):
    """Unit quaternion of rotation ``R`` (Shepperd's method; sign arbitrary). Written here because
    scipy's ``Rotation.from_matrix`` cannot be called from a numba kernel."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q[0] = 0.25 * s
        q[1] = (R[2, 1] - R[1, 2]) / s
        q[2] = (R[0, 2] - R[2, 0]) / s
        q[3] = (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q[0] = (R[2, 1] - R[1, 2]) / s
        q[1] = 0.25 * s
        q[2] = (R[0, 1] + R[1, 0]) / s
        q[3] = (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q[0] = (R[0, 2] - R[2, 0]) / s
        q[1] = (R[0, 1] + R[1, 0]) / s
        q[2] = 0.25 * s
        q[3] = (R[1, 2] + R[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q[0] = (R[1, 0] - R[0, 1]) / s
        q[1] = (R[0, 2] + R[2, 0]) / s
        q[2] = (R[1, 2] + R[2, 1]) / s
        q[3] = 0.25 * s
    nrm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    for k in range(4):
        q[k] /= nrm


@njit(cache=True, nogil=True, inline="always")
def _fold(x, a, b):
    """``(|q_a - s q_b|^2, |q_a + s q_b|^2)`` of quaternion rows ``a``, ``b``, with ``s`` the sign
    of ``q_a . q_b`` (the sign fold: ``q`` and ``-q`` are one rotation), the smaller first: the
    two terms of SPEC 7's attitude distance, which :func:`_dist` takes."""
    s = 0.0
    for k in range(4):
        s += x[a, k] * x[b, k]
    sg = 1.0 if s >= 0.0 else -1.0
    dm = 0.0
    dp = 0.0
    for k in range(4):
        u = x[a, k] - sg * x[b, k]
        v = x[a, k] + sg * x[b, k]
        dm += u * u
        dp += v * v
    # the smaller first whatever the rounding: for (near-)orthogonal quaternions the sign of the
    # dot is noise (an exact 0 is "+" for q_b and for -q_b alike), and the larger first would give
    # an angle above pi, one for q_b and another for -q_b (found by a review on the 24 rotations
    # of the cube: one kernel returned pi, another pi + 1 ulp)
    return min(dm, dp), max(dm, dp)


@njit(**LEAF)
def _dist(x, a, b, angular):
    """SPEC 7 distance of rows ``a``, ``b``: Euclidean, or the rotation angle of unit
    quaternions."""
    if angular:
        # angle between rotations from unit quaternions, with the half-angle form
        # 4 atan2(|qa - qb|, |qa + qb|) (sign-folded; the atan2 is a quarter of the rotation
        # angle, as qa . qb = cos(angle / 2)) that keeps full precision near 0
        dm, dp = _fold(x, a, b)
        return 4.0 * math.atan2(math.sqrt(dm), math.sqrt(dp))
    s = 0.0
    for k in range(x.shape[1]):
        u = x[a, k] - x[b, k]
        s += u * u
    return math.sqrt(s)
