"""Synchronization errors (SPEC 7): ``e_p = max_ij |z_i - z_j|``, ``e_R = max_ij angle(R_i^T R_j)``.

Both are diameters of a point set under a metric (Euclidean; the geodesic angle on SO(3)). The
kernels find them exactly without visiting every pair: sorted by distance ``r_a`` from a reference
point, a pair can only beat the best diameter ``D`` found so far if ``r_a + r_b > D`` (triangle
inequality), which prunes nearly all pairs of a compact cloud. The dense functions are the O(n^2)
reference the tests compare against.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .so3 import rotation_angle


@njit(cache=True)
def _quat(R, q):
    """Unit quaternion of rotation ``R`` (Shepperd's method; sign arbitrary)."""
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


@njit(cache=True)
def _dist(x, a, b, angular):
    if angular:
        # angle between rotations from unit quaternions, with the half-angle form
        # 2 atan2(|qa - qb|, |qa + qb|) (sign-folded) that keeps full precision near 0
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
        return 4.0 * math.atan2(math.sqrt(dm), math.sqrt(dp))
    s = 0.0
    for k in range(x.shape[1]):
        u = x[a, k] - x[b, k]
        s += u * u
    return math.sqrt(s)


@njit(cache=True)
def _diameter(x, angular):
    """Exact diameter of points ``x`` (n, d) with triangle-inequality pruning."""
    n = x.shape[0]
    if n < 2:
        return 0.0
    rad = np.empty(n)
    for a in range(n):
        rad[a] = _dist(x, a, 0, angular)  # reference: point 0
    order = np.argsort(-rad)
    far = order[0]
    D = 0.0
    for b in range(n):
        d = _dist(x, far, b, angular)
        if d > D:
            D = d
    for ia in range(n - 1):
        a = order[ia]
        if rad[a] + rad[order[ia + 1]] <= D:
            break
        for ib in range(ia + 1, n):
            b = order[ib]
            if rad[a] + rad[b] <= D:
                break
            d = _dist(x, a, b, angular)
            if d > D:
                D = d
    return D


@njit(cache=True)
def errors_env(p, R, offsets, quat_buf, z_buf):
    """``(e_p, e_R)`` for one env (SPEC 7)."""
    n = p.shape[0]
    for i in range(n):
        for k in range(3):
            z_buf[i, k] = p[i, k] + offsets[i, k]
        _quat(R[i], quat_buf[i])
    return _diameter(z_buf, False), _diameter(quat_buf, True)


def sync_errors(p, R, offsets) -> tuple:
    """``(e_p, e_R)`` arrays over leading batch dims, via the pruned kernels (SPEC 7)."""
    p = np.ascontiguousarray(p, dtype=float)
    R = np.ascontiguousarray(R, dtype=float)
    offsets = np.ascontiguousarray(offsets, dtype=float)
    lead = p.shape[:-2]
    n = p.shape[-2]
    pf = p.reshape(-1, n, 3)
    Rf = R.reshape(-1, n, 3, 3)
    ep = np.empty(pf.shape[0])
    eR = np.empty(pf.shape[0])
    qb = np.empty((n, 4))
    zb = np.empty((n, 3))
    for e in range(pf.shape[0]):
        ep[e], eR[e] = errors_env(pf[e], Rf[e], offsets, qb, zb)
    return ep.reshape(lead), eR.reshape(lead)


def sync_errors_dense(p, R, offsets) -> tuple:
    """O(n^2) reference of :func:`sync_errors`."""
    z = np.asarray(p, dtype=float) + np.asarray(offsets, dtype=float)
    ep = np.linalg.norm(z[..., :, None, :] - z[..., None, :, :], axis=-1).max(axis=(-2, -1))
    R = np.asarray(R, dtype=float)
    rel = np.einsum("...ikl,...jkm->...ijlm", R, R)
    eR = rotation_angle(rel).max(axis=(-2, -1))
    return ep, eR


def is_synchronized(e_p, e_R, eps_p: float, eps_R: float):
    """``e_p < eps_p`` and ``e_R < eps_R`` (SPEC 7)."""
    return (np.asarray(e_p) < eps_p) & (np.asarray(e_R) < eps_R)
