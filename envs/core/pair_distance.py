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


@njit(cache=True, nogil=True, inline="always")
def quat_scalars(R00, R01, R02, R10, R11, R12, R20, R21, R22):
    """Unit quaternion ``(q0, q1, q2, q3)`` of the rotation with these entries (Shepperd's
    method, sign arbitrary; SPEC 7's attitudes as points). Written here because scipy's
    ``Rotation.from_matrix`` cannot be called from a numba kernel. Shepperd's four cases are
    selected, not branched to: each case computes what the branch would (the same operations,
    the same bits), so a loop over bodies has no branch to mispredict on random attitudes (10
    bodies: 12.5 against 25.6 ns a body, scalar code either way; benchmarks/README.md run 18)."""
    tr = R00 + R11 + R22
    c0 = tr > 0.0
    c1 = (not c0) & (R00 > R11) & (R00 > R22)
    c2 = (not c0) & (not c1) & (R11 > R22)
    c3 = (not c0) & (not c1) & (not c2)
    arg = tr + 1.0 if c0 else ((1.0 + R00 - R11 - R22) if c1 else
                               ((1.0 + R11 - R00 - R22) if c2 else (1.0 + R22 - R00 - R11)))
    s = 2.0 * math.sqrt(arg)
    h = 0.25 * s
    # the off-diagonal combinations: case 0 (tr > 0) takes a, b, c; case 1 a, d, f; case 2
    # b, d, g; case 3 c, f, g
    a = R21 - R12
    b = R02 - R20
    c = R10 - R01
    d = R01 + R10
    f = R02 + R20
    g = R12 + R21
    q0 = h if c0 else (a if c1 else (b if c2 else c)) / s
    q1 = h if c1 else (a if c0 else (d if c2 else f)) / s
    q2 = h if c2 else (b if c0 else (d if c1 else g)) / s
    q3 = h if c3 else (c if c0 else (f if c1 else g)) / s
    nrm = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    return q0 / nrm, q1 / nrm, q2 / nrm, q3 / nrm


@njit(**LEAF)
def _quat(R, q):
    """:func:`quat_scalars` of rotation ``R`` (3, 3) into ``q`` (4,)."""
    q[0], q[1], q[2], q[3] = quat_scalars(R[0, 0], R[0, 1], R[0, 2], R[1, 0], R[1, 1], R[1, 2],
                                          R[2, 0], R[2, 1], R[2, 2])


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
