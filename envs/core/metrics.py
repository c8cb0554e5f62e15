"""Synchronization errors (SPEC 7): ``e_p = max_ij |z_i - z_j|``, ``e_R = max_ij angle(R_i^T R_j)``.

Both are diameters of a point set: of ``z`` under the Euclidean metric, of the attitudes under the
rotation angle (computed from unit quaternions, :func:`_dist`). The kernels return exactly the
largest :func:`_dist` over all pairs, bit for bit what checking every pair gives, without
checking every pair:

- ``e_p``, and ``e_R`` of a *compact* attitude cloud (all within ``pi/2 - 0.02`` of their mean,
  where the sign-aligned quaternion chord orders pairs as the angle does): triangle-inequality
  pruning through the centroid (:func:`_pruned`), which leaves a handful of pairs for a compact
  cloud and degrades gracefully (to all pairs) for adversarial ones such as points on a sphere;
- ``e_R`` of a *spread* cloud (typical under random actions: the largest angle is then close to
  pi): the smallest ``|q_a . q_b|`` over all pairs, screened in float32 and, from 8,192
  attitudes, visited in a k-d tree's order (:mod:`envs.core.spread_search`). Still O(n^2).

Bounds and screens keep margins (``_EVAL``, ``_PRUNE``) far above rounding, so no pair that could
hold the maximum is skipped. The dense functions are the O(n^2) references the tests compare
against.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from . import LEAF
from .neighbours import radix_argsort
from .pair_distance import _EVAL, _dist, quat_scalars
from .so3 import rotation_angle
from .spread_search import _spread_angle, _spread_angle_threads

# Skip margin of the pruned search, far above rounding (~1e-15): a pair is skipped only when a
# bound puts it below the best by more than _PRUNE (and evaluated exactly within _EVAL, from
# pair_distance.py).
_PRUNE = 2e-10
# Up to this many points (or survivors of the point filter) every pair is checked.
_ALL_PAIRS = 32
# Attitudes whose quaternions all lie within pi/4 - 0.01 of one unit quaternion c (rotation angle
# below pi/2 - 0.02 from c) form a compact cloud: signs aligned to c, every pairwise dot product is
# above sin(0.02), so the aligned chord |q_a - q_b| orders pairs exactly as their rotation angle.
_COMPACT_DOT = math.cos(math.pi / 4 - 0.01)


@njit(cache=True, nogil=True, inline="always")
def _key(x, a, b):
    """Squared Euclidean distance of rows ``a``, ``b``, summed as :func:`_dist` does."""
    s = 0.0
    for k in range(x.shape[1]):
        u = x[a, k] - x[b, k]
        s += u * u
    return s


@njit(**LEAF)
def _all_pairs(x, idx, m, angular):
    """Diameter over the ``m`` points ``x[idx[:m]]`` by checking every pair.

    Euclidean: ``sqrt`` of the largest key. Angular (``x`` sign-aligned quaternions of a compact
    cloud): the largest :func:`_dist` among pairs whose key is within ``_EVAL`` of the largest."""
    best = 0.0
    for ia in range(m - 1):
        for ib in range(ia + 1, m):
            k = _key(x, idx[ia], idx[ib])
            if k > best:
                best = k
    if not angular:
        return math.sqrt(best)
    val = 0.0
    thr = (1.0 - _EVAL) * best
    for ia in range(m - 1):
        for ib in range(ia + 1, m):
            if _key(x, idx[ia], idx[ib]) >= thr:
                d = _dist(x, idx[ia], idx[ib], True)
                if d > val:
                    val = d
    return val


@njit(cache=True, nogil=True)
def _pruned(x, angular, rad, idx, keys):
    """Exact diameter of the rows of ``x`` (Euclidean keys; see :func:`_all_pairs` for angular).

    Bounds by the triangle inequality through the centroid ``c``: ``|x_a - x_b| <= r_a + r_b``
    with ``r_a = |x_a - c|``. A lower bound ``D`` from two farthest-point sweeps removes every
    point with ``r_a + max r < D``; the rest are visited in decreasing ``r`` and a pair is skipped
    once ``r_a + r_b < D``. Skips use the margin ``_PRUNE``, so no pair within ``_EVAL`` of the
    true maximum is skipped despite rounding."""
    n, d = x.shape
    for a in range(n):
        idx[a] = a
    if n <= _ALL_PAIRS:
        return _all_pairs(x, idx, n, angular)
    c = np.zeros(d)
    for a in range(n):
        for k in range(d):
            c[k] += x[a, k]
    for k in range(d):
        c[k] /= n
    far = np.int64(0)  # not 0: a literal passed on compiles the callee again, as Literal[int](0)
    for a in range(n):
        s = 0.0
        for k in range(d):
            u = x[a, k] - c[k]
            s += u * u
        rad[a] = math.sqrt(s)
        if rad[a] > rad[far]:
            far = a
    rho = rad[far]
    best = 0.0
    val = 0.0
    src = far
    for _ in range(2):  # farthest-point sweeps: from the farthest from c, then from its farthest
        nxt = src
        for b in range(n):
            keys[b] = _key(x, src, b)
            if keys[b] > keys[nxt]:
                nxt = b
        if keys[nxt] > best:
            best = keys[nxt]
        if angular:
            thr = (1.0 - _EVAL) * best
            for b in range(n):
                if keys[b] >= thr:
                    v = _dist(x, src, b, True)
                    if v > val:
                        val = v
        src = nxt
    if best == 0.0:
        return 0.0  # every point equals the farthest one
    lim = (1.0 - _PRUNE) * best
    m = np.int64(0)
    for a in range(n):
        s = rad[a] + rho
        if s * s >= lim:
            idx[m] = a
            m += 1
    if m <= _ALL_PAIRS:
        v = _all_pairs(x, idx, m, angular)
        return max(v, math.sqrt(best)) if not angular else max(v, val)
    for t in range(m):
        keys[t] = rad[idx[t]]
    # bits of floats >= 0 sort as the floats: decreasing radius is the ascending order reversed
    order = radix_argsort(keys[:m].view(np.int64))[::-1].copy()
    for t in range(m):
        keys[t] = rad[idx[order[t]]]  # survivors' radii, decreasing
        order[t] = idx[order[t]]
    for ia in range(m - 1):
        a = order[ia]
        s = keys[ia] + keys[ia + 1]
        if s * s < lim:
            break
        for ib in range(ia + 1, m):
            s = keys[ia] + keys[ib]
            if s * s < lim:
                break
            b = order[ib]
            k = _key(x, a, b)
            if k > best:
                best = k
                lim = (1.0 - _PRUNE) * best
            if angular and k >= (1.0 - _EVAL) * best:
                v = _dist(x, a, b, True)
                if v > val:
                    val = v
    return val if angular else math.sqrt(best)


def errors_workspace(n):
    """Scratch arrays of :func:`errors_env_ws` for ``n`` bodies (reusable across envs), carved
    from two buffers; the last, one entry per pair, only up to ``SMALL_BODIES``
    (:func:`errors_env_small`)."""
    pairs = n * (n - 1) // 2 if n <= _ALL_PAIRS else 0
    f = np.empty(17 * n + pairs)
    i = np.empty(2 * n, np.int64)
    return (f[:4 * n].reshape((n, 4)), f[4 * n:7 * n].reshape((n, 3)), f[7 * n:8 * n], i[:n],
            f[8 * n:9 * n], f[9 * n:13 * n].reshape((n, 4)), f[13 * n:17 * n].reshape((4, n)),
            i[n:], f[17 * n:])


errors_workspace_jit = njit(cache=True, nogil=True)(errors_workspace)


@njit(cache=True, nogil=True)
def _align(x, q):
    """Write into ``q`` the quaternions ``x`` (n >= 1, 4) sign-aligned to a reference near their
    mean; return whether the cloud is compact (all within ``_COMPACT_DOT`` of it)."""
    n = x.shape[0]
    # the reference of the compact test: the mean of the quaternions sign-aligned to the first
    # (much tighter than the first one itself, e.g. for any large cloud within pi/4 of I)
    c = np.zeros(4)
    for a in range(n):
        s = x[a, 0] * x[0, 0] + x[a, 1] * x[0, 1] + x[a, 2] * x[0, 2] + x[a, 3] * x[0, 3]
        sg = 1.0 if s >= 0.0 else -1.0
        for k in range(4):
            c[k] += sg * x[a, k]
    nc = math.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2] + c[3] * c[3])
    if not nc > 1e-6 * n:
        for k in range(4):
            c[k] = x[0, k]
        nc = 1.0
    compact = True
    for a in range(n):
        s = (x[a, 0] * c[0] + x[a, 1] * c[1] + x[a, 2] * c[2] + x[a, 3] * c[3]) / nc
        sg = 1.0 if s >= 0.0 else -1.0
        for k in range(4):
            q[a, k] = sg * x[a, k]  # exact: _dist folds signs, so it sees the same pairs
        if sg * s < _COMPACT_DOT:
            compact = False
    return compact


@njit(cache=True, nogil=True)
def _diameter_ws(x, angular, rad, idx, keys, q, qt, idx2):
    """Exact diameter of points ``x`` (n, d): Euclidean, or for unit quaternions (n, 4) the largest
    rotation angle; both equal the largest :func:`_dist` over all pairs. ``rad``, ``keys`` (n,),
    ``idx``, ``idx2`` (n,) int, ``q`` (n, 4) and ``qt`` (4, n) are scratch."""
    n = x.shape[0]
    if n < 2:
        return 0.0
    if not angular:
        return _pruned(x, angular, rad, idx, keys)
    compact = _align(x, q)
    if compact:
        return _pruned(q, angular, rad, idx, keys)
    return _spread_angle(q, qt, idx, idx2)


@njit(cache=True, nogil=True)
def _diameter(x, angular):
    """:func:`_diameter_ws` with its own scratch."""
    n = x.shape[0]
    return _diameter_ws(x, angular, np.empty(n), np.empty(n, np.int64), np.empty(n),
                        np.empty((n, 4)), np.empty((4, n)), np.empty(n, np.int64))


@njit(cache=True, nogil=True)
def _diameter_dense(x, angular):
    """Reference: the largest :func:`_dist` over all pairs, every pair visited."""
    D = 0.0
    for a in range(x.shape[0] - 1):
        for b in range(a + 1, x.shape[0]):
            d = _dist(x, a, b, angular)
            if d > D:
                D = d
    return D


@njit(**LEAF)
def _points(p, R, offsets, z_buf, quat_buf, idx):
    """The errors' point sets (SPEC 7): ``z_i = p_i + offset_i`` and each ``R_i``'s unit
    quaternion; ``idx`` = 0, 1, ..."""
    for i in range(p.shape[0]):
        for k in range(3):
            z_buf[i, k] = p[i, k] + offsets[i, k]
        idx[i] = i
    _quats(R, quat_buf)


@njit(**LEAF)
def _quats(R, quat_buf):
    """Each ``R_i``'s unit quaternion into row ``i`` of ``quat_buf``, in one loop without
    branches (:func:`~envs.core.pair_distance.quat_scalars`)."""
    for i in range(R.shape[0]):
        (quat_buf[i, 0], quat_buf[i, 1], quat_buf[i, 2], quat_buf[i, 3]) = quat_scalars(
            R[i, 0, 0], R[i, 0, 1], R[i, 0, 2], R[i, 1, 0], R[i, 1, 1], R[i, 1, 2], R[i, 2, 0],
            R[i, 2, 1], R[i, 2, 2])


@njit(cache=True, nogil=True, inline="always")
def errors_env_ws(p, R, offsets, ws):
    """``(e_p, e_R)`` for one env (SPEC 7), scratch ``ws`` from :func:`errors_workspace`."""
    quat_buf, z_buf, rad, idx, keys, q, qt, idx2, pairs = ws
    _points(p, R, offsets, z_buf, quat_buf, idx)
    # `angular` as a run-time value: literal True/False would compile every callee twice
    angular = quat_buf.shape[1] == 4
    return (_diameter_ws(z_buf, not angular, rad, idx, keys, q, qt, idx2),
            _diameter_ws(quat_buf, angular, rad, idx, keys, q, qt, idx2))


# The attitudes' all-pairs screen (:func:`_angle_all_pairs`): by ``|q_a . q_b|`` (4 products a
# pair, no division), whose rounding is below ~1e-15, kept within _DOT_MARGIN of the smallest; when
# the largest angle is small (1 - min |q_a . q_b| below _DOT_CLOSE: angles under ~0.028 rad),
# where ``1 - |q_a . q_b|`` has cancelled to a few digits and the margin would keep every pair, by
# the fold's ``|q_a - s q_b|^2`` instead (relative precision at any angle). Either screen keeps
# every pair that can hold the largest _dist; _DOT_CLOSE only picks the faster one.
_DOT_MARGIN = 1e-11
_DOT_CLOSE = 1e-4


@njit(**LEAF)
def _angle_all_pairs(x, n, keys):
    """``e_R`` of SPEC 7: the largest :func:`_dist` (angular) over all pairs of the first ``n``
    quaternion rows of ``x``, any cloud: the pairs the screen above keeps are evaluated exactly
    (a pair whose angle is at least the largest up to rounding, ~1e-15 relative, has
    ``|q_a . q_b|`` within ~4e-15 of the smallest, or its ``|q_a - s q_b|^2`` within a relative
    ``_EVAL`` of the largest). ``keys``: scratch, one per pair."""
    smin = 2.0
    t = 0
    for a in range(n - 1):
        x0 = x[a, 0]
        x1 = x[a, 1]
        x2 = x[a, 2]
        x3 = x[a, 3]
        for b in range(a + 1, n):
            s = x0 * x[b, 0] + x1 * x[b, 1] + x2 * x[b, 2] + x3 * x[b, 3]
            keys[t] = s  # signed: the fold's sign below, if the second screen runs
            t += 1
            s = abs(s)
            smin = s if s < smin else smin
    spread = 1.0 - smin >= _DOT_CLOSE
    if spread:
        thr = smin + _DOT_MARGIN
    else:
        best = 0.0
        t = 0
        for a in range(n - 1):
            for b in range(a + 1, n):
                sg = 1.0 if keys[t] >= 0.0 else -1.0
                k = 0.0
                for c in range(4):
                    u = x[a, c] - sg * x[b, c]
                    k += u * u
                keys[t] = k
                t += 1
                best = k if k > best else best
        thr = (1.0 - _EVAL) * best
    val = 0.0
    t = 0
    for a in range(n - 1):
        for b in range(a + 1, n):
            if (abs(keys[t]) <= thr) if spread else (keys[t] >= thr):
                d = _dist(x, a, b, True)
                if d > val:
                    val = d
            t += 1
    return val


@njit(**LEAF)
def _diameter_all_pairs(z, n):
    """``e_p`` of SPEC 7: the largest Euclidean distance over all pairs of the first ``n`` rows
    of ``z`` (n, 3): the ``sqrt`` of the largest squared distance, summed as :func:`_key` does
    (so the value of :func:`_all_pairs`, without its index array)."""
    best = 0.0
    for a in range(n - 1):
        z0 = z[a, 0]
        z1 = z[a, 1]
        z2 = z[a, 2]
        for b in range(a + 1, n):
            u0 = z0 - z[b, 0]
            u1 = z1 - z[b, 1]
            u2 = z2 - z[b, 2]
            k = u0 * u0 + u1 * u1 + u2 * u2
            best = k if k > best else best
    return math.sqrt(best)


#: up to this many bodies :func:`errors_env_small` gives what :func:`errors_env_ws` gives
SMALL_BODIES = _ALL_PAIRS


@njit(cache=True, nogil=True)
def errors_env_small(p, R, offsets, ws):
    """:func:`errors_env_ws` for at most ``SMALL_BODIES`` bodies, bit for bit (both return the
    largest :func:`_dist` over all pairs, SPEC 7), by checking every pair: far less code to compile
    than the pruned search, which only pays for more bodies."""
    quat_buf, z_buf, rad, idx, keys, q, qt, idx2, pairs = ws
    n = p.shape[0]
    if pairs.shape[0] < n * (n - 1) // 2:  # a workspace for more bodies than SMALL_BODIES
        ws = (quat_buf, z_buf, rad, idx, keys, q, qt, idx2, np.empty(n * (n - 1) // 2))
    return errors_env_small_ws(p, R, offsets, ws)


@njit(**LEAF)
def errors_env_small_ws(p, R, offsets, ws):
    """:func:`errors_env_small` with ``ws`` holding a slot per pair (``errors_workspace(n)`` for
    ``n <= SMALL_BODIES``): allocates nothing (the few-bodies kernels call it once per env)."""
    quat_buf, z_buf, rad, idx, keys, q, qt, idx2, pairs = ws
    n = p.shape[0]
    if pairs.shape[0] < n * (n - 1) // 2:  # it would write past the end: refuse
        raise ValueError("errors_env_small_ws: ws has no slot per pair; use errors_env_small")
    _points(p, R, offsets, z_buf, quat_buf, idx)
    return _diameter_all_pairs(z_buf, n), _angle_all_pairs(quat_buf, n, pairs)


@njit(cache=True, nogil=True)
def errors_positions(p, offsets, ws):
    """``e_p`` of :func:`errors_env_ws` (SPEC 7), with its share of ``ws``: one part of a split
    env's errors, which another thread's :func:`errors_attitudes` may run beside."""
    quat_buf, z_buf, rad, idx, keys, q, qt, idx2, pairs = ws
    for i in range(p.shape[0]):
        for k in range(3):
            z_buf[i, k] = p[i, k] + offsets[i, k]
    angular = quat_buf.shape[1] == 4  # (as in errors_env_ws)
    return _diameter_ws(z_buf, not angular, rad, idx, keys, q, qt, idx2)


@njit(cache=True, nogil=True)
def errors_attitudes(R, ws):
    """The other part: the attitudes' quaternions, sign-aligned into ``ws``'s ``q``, and
    ``(e_R, True)`` for a compact cloud, else ``(0.0, False)`` (then :func:`_spread_angle_threads`
    of ``q`` gives ``e_R``). Its scratch (``qt``'s rows and ``idx2``) is not the other part's."""
    quat_buf, z_buf, rad, idx, keys, q, qt, idx2, pairs = ws
    n = R.shape[0]
    _quats(R, quat_buf)
    if n < 2:
        return 0.0, True
    angular = quat_buf.shape[1] == 4
    # as _diameter_ws goes on after its own _align
    if _align(quat_buf, q):
        return _pruned(q, angular, qt[0], idx2, qt[1]), True
    return 0.0, False


@njit(cache=True, nogil=True, inline="always")
def errors_env_threads(p, R, offsets, ws, chunks):
    """:func:`errors_env_ws` on numba's threads (inside a parallel kernel), bit for bit:
    :func:`errors_positions` on one thread while another runs :func:`errors_attitudes`; a spread
    cloud's search is then split between ``chunks`` threads (:func:`_spread_angle_threads`).
    The split kernel runs the same parts beside its sensing instead
    (:mod:`envs.core.step_kernel`); this standalone form serves :func:`errors_env_parallel`."""
    q = ws[5]
    qt = ws[6]
    out = np.zeros(2)
    compact = np.ones(1, np.bool_)
    for c in prange(2):
        if c == 0:
            out[0] = errors_positions(p, offsets, ws)
        else:
            out[1], compact[0] = errors_attitudes(R, ws)
    if not compact[0]:
        out[1] = _spread_angle_threads(q, qt, chunks)
    return out[0], out[1]


@njit(cache=True, nogil=True, parallel=True)
def errors_env_parallel(p, R, offsets, chunks):
    """:func:`errors_env_threads` with its own scratch (tests compare it with errors_env)."""
    return errors_env_threads(p, R, offsets, errors_workspace_jit(p.shape[0]), chunks)


@njit(cache=True, nogil=True)
def errors_env(p, R, offsets, quat_buf, z_buf):
    """``(e_p, e_R)`` for one env (SPEC 7)."""
    n = p.shape[0]
    return errors_env_ws(p, R, offsets, (quat_buf, z_buf, np.empty(n), np.empty(n, np.int64),
                                         np.empty(n), np.empty((n, 4)), np.empty((4, n)),
                                         np.empty(n, np.int64), np.empty(0)))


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
