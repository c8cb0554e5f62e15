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
  pi): the smallest ``|q_a . q_b|`` over all pairs by a vectorized float32 screen of blocks of
  rows against tiles of columns, then an exact look at the few rows and tiles it flags
  (:func:`_spread_angle`): ~0.14 ns a pair; from ``_ORDER_MIN`` attitudes in a k-d tree's order
  (built on the threads of a parallel kernel, :func:`_order_threads`), where a block and a tile
  whose caps keep every product away from the smallest are skipped (37 % of them screened at
  100,000 uniform attitudes). Still O(n^2). Clouds with many near-ties
  (a great circle, two clusters a half-turn apart) are kept near that cost by a seeded running
  minimum, a float64 second screen and pruned candidates; only exact ties beyond half of the
  candidate buffer fall back to every pair.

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
from .so3 import rotation_angle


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
    of ``q_a . q_b`` (the sign fold: ``q`` and ``-q`` are one rotation)."""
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
    return dm, dp


@njit(**LEAF)
def _dist(x, a, b, angular):
    """SPEC 7 distance of rows ``a``, ``b``: Euclidean, or the rotation angle of unit
    quaternions."""
    if angular:
        # angle between rotations from unit quaternions, with the half-angle form
        # 2 atan2(|qa - qb|, |qa + qb|) (sign-folded) that keeps full precision near 0
        dm, dp = _fold(x, a, b)
        return 4.0 * math.atan2(math.sqrt(dm), math.sqrt(dp))
    s = 0.0
    for k in range(x.shape[1]):
        u = x[a, k] - x[b, k]
        s += u * u
    return math.sqrt(s)


# Relative margins of the exact search, far above rounding (~1e-15) and far below any gap that
# matters: a pair is evaluated exactly when its key is within _EVAL of the best key so far, and
# skipped only when a bound puts it below the best by more than _PRUNE.
_EVAL = 1e-10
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


# The spread search screens pairs in float32: components rounded to float32, then four products
# and three sums, move a dot product of unit quaternions by at most ~6 * 2^-24 = 3.6e-7 (and
# fastmath's reordering by no more); the screen's margin is ten times that.
_SCREEN32 = 4e-6
# Columns per screened tile: a tile flagged by the screen is checked exactly, row by row.
_TILE = 256
_TILE_ORDERED = 128  # smaller tiles have smaller caps
# From this many attitudes the search visits them in a k-d tree's order and skips the (block,
# tile) pairs whose caps bound every |dot| above the threshold. Measured: at 10,000 uniform
# attitudes about as fast as the index order (caps keep 80 % of the pairs), 1.7-1.9x faster on
# rotations within 2-3 rad of one; at 20,000, 2-2.3x; at 100,000, 37 % of the pairs kept (uniform).
_ORDER_MIN = 8192


# fastmath without nnan/ninf: the threshold starts at inf and a NaN attitude must not be poison
_SCREEN_FLAGS = {"reassoc", "nsz", "contract", "arcp", "afn"}


@njit(fastmath=_SCREEN_FLAGS, **LEAF)
def _screen8(y0, y1, y2, y3, a, n, b0, b1, T):
    """Bit ``r`` (0..7) set when some ``b0 <= b < b1`` has ``|y_(a+r) . y_b| <= T`` in float32
    (columns ``y0..y3`` of the transposed quaternions; rows past ``n - 1`` are row ``n - 1``).
    Screening only: fastmath reorders the float32 sums, inside the caller's margin. Eight rows
    share each column's loads (four measured 25 % slower at 100,000 bodies)."""
    r0 = min(a + 0, n - 1)
    r1 = min(a + 1, n - 1)
    r2 = min(a + 2, n - 1)
    r3 = min(a + 3, n - 1)
    r4 = min(a + 4, n - 1)
    r5 = min(a + 5, n - 1)
    r6 = min(a + 6, n - 1)
    r7 = min(a + 7, n - 1)
    x00, x01, x02, x03 = y0[r0], y1[r0], y2[r0], y3[r0]
    x10, x11, x12, x13 = y0[r1], y1[r1], y2[r1], y3[r1]
    x20, x21, x22, x23 = y0[r2], y1[r2], y2[r2], y3[r2]
    x30, x31, x32, x33 = y0[r3], y1[r3], y2[r3], y3[r3]
    x40, x41, x42, x43 = y0[r4], y1[r4], y2[r4], y3[r4]
    x50, x51, x52, x53 = y0[r5], y1[r5], y2[r5], y3[r5]
    x60, x61, x62, x63 = y0[r6], y1[r6], y2[r6], y3[r6]
    x70, x71, x72, x73 = y0[r7], y1[r7], y2[r7], y3[r7]
    # float32 counts (exact up to 2^24): int64 ones would halve the vector width
    c0 = c1 = c2 = c3 = c4 = c5 = c6 = c7 = np.float32(0.0)
    # slices, looped from 0: an index from b0 could be negative for numba, whose wraparound
    # then turns the loads into gathers (measured: 3x slower)
    v0 = y0[b0:b1]
    v1 = y1[b0:b1]
    v2 = y2[b0:b1]
    v3 = y3[b0:b1]
    for b in range(v0.shape[0]):
        u0 = v0[b]
        u1 = v1[b]
        u2 = v2[b]
        u3 = v3[b]
        c0 += np.float32(abs(x00 * u0 + x01 * u1 + x02 * u2 + x03 * u3) <= T)
        c1 += np.float32(abs(x10 * u0 + x11 * u1 + x12 * u2 + x13 * u3) <= T)
        c2 += np.float32(abs(x20 * u0 + x21 * u1 + x22 * u2 + x23 * u3) <= T)
        c3 += np.float32(abs(x30 * u0 + x31 * u1 + x32 * u2 + x33 * u3) <= T)
        c4 += np.float32(abs(x40 * u0 + x41 * u1 + x42 * u2 + x43 * u3) <= T)
        c5 += np.float32(abs(x50 * u0 + x51 * u1 + x52 * u2 + x53 * u3) <= T)
        c6 += np.float32(abs(x60 * u0 + x61 * u1 + x62 * u2 + x63 * u3) <= T)
        c7 += np.float32(abs(x70 * u0 + x71 * u1 + x72 * u2 + x73 * u3) <= T)
    return (np.int64(c0 > 0) | (np.int64(c1 > 0) << 1) | (np.int64(c2 > 0) << 2)
            | (np.int64(c3 > 0) << 3) | (np.int64(c4 > 0) << 4) | (np.int64(c5 > 0) << 5)
            | (np.int64(c6 > 0) << 6) | (np.int64(c7 > 0) << 7))


@njit(fastmath=_SCREEN_FLAGS, **LEAF)
def _count_near(xt, x0, x1, x2, x3, b0, b1, T):
    """How many ``b0 <= b < b1`` have ``|x . xt[:, b]| <= T``, in float64 (the second screen, of
    a row of a tile the float32 one flagged: fastmath reorders each sum by ~1e-16, far inside
    the caller's margin)."""
    v0 = xt[0, b0:b1]
    v1 = xt[1, b0:b1]
    v2 = xt[2, b0:b1]
    v3 = xt[3, b0:b1]
    c = 0
    for b in range(v0.shape[0]):
        c += abs(x0 * v0[b] + x1 * v1[b] + x2 * v2[b] + x3 * v3[b]) <= T
    return c


@njit(cache=True, nogil=True, inline="always")
def _absdot(q, a, b):
    return abs(q[a, 0] * q[b, 0] + q[a, 1] * q[b, 1] + q[a, 2] * q[b, 2] + q[a, 3] * q[b, 3])


@njit(cache=True, nogil=True)
def _spread_angle(q, qt, cand_a, cand_b):
    """Largest pairwise rotation angle of quaternions ``q`` (n, 4) of a spread cloud.

    The angle is ``2 acos(|q_a . q_b|)``, decreasing in ``|q_a . q_b|``: find the smallest
    ``|dot|`` ``s*`` over all pairs, then evaluate :func:`_dist` on every pair with
    ``|dot| <= s* + _EVAL`` (only used when some angle exceeds ``pi/2 - 0.02``, where ``acos`` is
    well conditioned, so no pair outside that set can have a larger angle). Blocks of rows are
    first screened in float32 against tiles of columns for ``|dot| <= s + 2 _EVAL + _SCREEN32``
    (``s`` the smallest so far); only the rows and tiles with a hit (a handful) are scanned
    exactly. ``qt`` (4, n), ``cand_a``, ``cand_b`` (n,) are scratch."""
    order = _order(q, qt)
    # np.int64: literal 0 and 1 would compile _spread_rows again beside the threaded caller's
    best, nc = _spread_rows(q, qt, order, _seed(order[1], qt), np.int64(0), np.int64(1), cand_a,
                            cand_b)
    if nc < 0:
        return _spread_angle_all(q)  # many near-ties (clustered attitudes)
    return _spread_value(q, best, cand_a, cand_b, nc)


@njit(**LEAF)
def _caps_into(x, size, cen, rad, g0, g1):
    """Centre (the normalized mean) and chord radius, rounded up, of runs ``g0 <= g < g1`` of
    ``size`` consecutive rows of ``x`` (unit quaternions) into ``cen[g]``, ``rad[g]``: every row
    of run ``g`` is within ``rad[g]`` of ``cen[g]``, a unit vector."""
    n = x.shape[0]
    for g in range(g0, g1):
        s0 = g * size
        s1 = min(s0 + size, n)
        c0 = 0.0
        c1 = 0.0
        c2 = 0.0
        c3 = 0.0
        for t in range(s0, s1):
            c0 += x[t, 0]
            c1 += x[t, 1]
            c2 += x[t, 2]
            c3 += x[t, 3]
        nrm = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2 + c3 * c3)
        if nrm > 0.0:
            cen[g, 0] = c0 / nrm
            cen[g, 1] = c1 / nrm
            cen[g, 2] = c2 / nrm
            cen[g, 3] = c3 / nrm
        else:
            for k in range(4):
                cen[g, k] = x[s0, k]
        r = 0.0
        for t in range(s0, s1):
            d = 0.0
            for k in range(4):
                u = x[t, k] - cen[g, k]
                d += u * u
            r = max(r, d)
        rad[g] = math.sqrt(r) * (1.0 + 1e-12) + 1e-12  # above any rounding of the chord


@njit(cache=True, nogil=True)
def _caps(x, size):
    """:func:`_caps_into` of every run of ``size`` rows: ``(centres, radii)``."""
    m = (x.shape[0] + size - 1) // size
    cen = np.empty((m, 4))
    rad = np.empty(m)
    _caps_into(x, size, cen, rad, np.int64(0), m)
    return cen, rad


@njit(cache=True, nogil=True, inline="always")
def _cap_bound(bc, br, kb, tc, tr, g):
    """A lower bound on ``|x . y|`` for every ``x`` within ``br[kb]`` of the unit ``bc[kb]`` and
    ``y`` within ``tr[g]`` of the unit ``tc[g]``: ``|c_b . c_t| - r_b - r_t - r_b r_t``."""
    d = abs(bc[kb, 0] * tc[g, 0] + bc[kb, 1] * tc[g, 1] + bc[kb, 2] * tc[g, 2]
            + bc[kb, 3] * tc[g, 3])
    return d - br[kb] - tr[g] - br[kb] * tr[g]


@njit(cache=True, nogil=True)
def _tile(n):
    """Columns per tile of the spread search over ``n`` attitudes."""
    return _TILE_ORDERED if n >= _ORDER_MIN else _TILE


@njit(cache=True, nogil=True)
def _select(perm, x, dim, lo, hi, kth):
    """Reorder rows ``lo:hi`` of ``x`` (and of ``perm`` with them) so that row ``kth`` holds the
    ``kth`` smallest component ``dim``, none larger before it and none smaller after (Hoare's
    selection; rows move rather than indices, so the scans read memory in order). The pivot's
    position comes from a fixed pseudo-random sequence, so that no order of the input makes
    every pass drop one row (a middle pivot measured quadratic on a crafted order)."""
    state = np.uint64(lo * 2654435761 + hi + 1)
    while hi - lo > 1:
        state = state * np.uint64(6364136223846793005) + np.uint64(1442695040888963407)
        piv = x[lo + np.int64((state >> np.uint64(33)) % np.uint64(hi - lo)), dim]
        i = lo
        j = hi - 1
        while i <= j:
            while x[i, dim] < piv:
                i += 1
            while x[j, dim] > piv:
                j -= 1
            if i <= j:
                t = perm[i]
                perm[i] = perm[j]
                perm[j] = t
                for k in range(4):
                    u = x[i, k]
                    x[i, k] = x[j, k]
                    x[j, k] = u
                i += 1
                j -= 1
        if kth <= j:
            hi = j + 1
        elif kth >= i:
            lo = i
        else:
            return


@njit(cache=True, nogil=True)
def _kd_split(perm, x, tile, lo, hi):
    """One split of the k-d order (:func:`_order`): rows ``lo:hi`` of ``x`` (and ``perm``)
    reordered about the median of their widest component, at a multiple of ``tile`` while the
    range is longer than two tiles, else of 8; the split's position, or -1 for a range that is
    not split."""
    m = hi - lo
    unit = tile if m > 2 * tile else 8
    left = (m // 2 + unit // 2) // unit * unit
    if m <= 8 or left <= 0 or left >= m:
        return np.int64(-1)
    wide = -1.0
    dim = np.int64(0)
    for k in range(4):
        mn = math.inf
        mx = -math.inf
        for t in range(lo, hi, max(1, m // 512)):  # a sample: only compactness depends on it
            v = x[t, k]
            mn = min(mn, v)
            mx = max(mx, v)
        if mx - mn > wide:
            wide = mx - mn
            dim = k
    _select(perm, x, dim, lo, hi, lo + left)
    return lo + left


@njit(cache=True, nogil=True)
def _kd_build(perm, x, tile, lo, hi):
    """Every split of the k-d order within rows ``lo:hi`` (:func:`_kd_split`, depth first).
    A split reads and moves only its own range's rows, so ranges can be built in any order, or
    at once on different threads, with the same result."""
    stack = np.empty((64, 2), np.int64)  # depth <= log2(n) + 1 <= 64
    stack[0, 0] = lo
    stack[0, 1] = hi
    top = 1
    while top > 0:
        top -= 1
        a = stack[top, 0]
        b = stack[top, 1]
        mid = _kd_split(perm, x, tile, a, b)
        if mid < 0:
            continue
        stack[top, 0] = a
        stack[top, 1] = mid
        stack[top + 1, 0] = mid
        stack[top + 1, 1] = b
        top += 2


@njit(**LEAF)
def _order_rows(x, qt, xt, p0, p1):
    """Rows ``p0 <= pos < p1`` of the ordered ``x`` transposed into ``xt`` and, in float32, into
    the first columns of ``qt`` viewed as float32."""
    t = qt.view(np.float32)
    for pos in range(p0, p1):
        for k in range(4):
            t[k, pos] = x[pos, k]
            xt[k, pos] = x[pos, k]


@njit(cache=True, nogil=True)
def _order(q, qt):
    """The spread search's order of the attitudes and the caps of its runs: ``(perm, xt, block
    centres, block radii, tile centres, tile radii)`` (``xt`` = ``q[perm]`` transposed, (4, n);
    :func:`_caps` of the runs of 8 and of :func:`_tile`), and ``xt`` in float32 into the first
    ``n`` columns of ``qt`` (4, n) viewed as float32 (4, 2n). From ``_ORDER_MIN`` attitudes the
    order is a k-d tree's (:func:`_kd_build`), so that the runs are compact; below it, the index
    order with infinite tile radii (no tile is skipped)."""
    n = q.shape[0]
    perm = np.arange(n)
    x = q.copy()
    tile = _tile(n)
    if n >= _ORDER_MIN:
        # np.int64: literals would compile _kd_build, _caps and _select once more (Literal[int])
        _kd_build(perm, x, tile, np.int64(0), n)
    xt = np.empty((4, n))
    _order_rows(x, qt, xt, np.int64(0), n)
    bc, br = _caps(x, np.int64(8))
    tc, tr = _caps(x, tile)
    if n < _ORDER_MIN:
        tr[:] = math.inf  # in index order no cap is compact: screen every tile
    return perm, xt, bc, br, tc, tr


@njit(cache=True, nogil=True, inline="always")
def _order_threads(q, qt, chunks):
    """:func:`_order` on ``chunks`` of numba's threads (inside a parallel kernel), bit for bit:
    the k-d order's first splits are made here until there are ``chunks`` ranges (or none left
    to split), each range is then built by a thread; the transposes and caps are dealt out by
    rows and runs. Below ``_ORDER_MIN`` attitudes, :func:`_order` (serial: a few microseconds of
    work, less than the threads' start measured at 1,000)."""
    n = q.shape[0]
    if n < _ORDER_MIN:
        return _order(q, qt)
    perm = np.arange(n)
    x = q.copy()
    tile = _tile(n)
    ranges = np.empty((2 * chunks, 2), np.int64)
    ranges[0, 0] = 0
    ranges[0, 1] = n
    nr = 1
    grew = True
    while nr < chunks and grew:
        grew = False
        nxt = np.empty((2 * nr, 2), np.int64)
        m = 0
        for r in range(nr):
            mid = _kd_split(perm, x, tile, ranges[r, 0], ranges[r, 1])
            if mid < 0:
                nxt[m, 0] = ranges[r, 0]
                nxt[m, 1] = ranges[r, 1]
                m += 1
            else:
                nxt[m, 0] = ranges[r, 0]
                nxt[m, 1] = mid
                nxt[m + 1, 0] = mid
                nxt[m + 1, 1] = ranges[r, 1]
                m += 2
                grew = True
        for r in range(m):
            ranges[r, 0] = nxt[r, 0]
            ranges[r, 1] = nxt[r, 1]
        nr = m
    for r in prange(nr):
        _kd_build(perm, x, tile, ranges[r, 0], ranges[r, 1])
    xt = np.empty((4, n))
    nb = (n + 7) // 8
    nt = (n + tile - 1) // tile
    bc = np.empty((nb, 4))
    br = np.empty(nb)
    tc = np.empty((nt, 4))
    tr = np.empty(nt)
    for c in prange(chunks):
        ci = np.int64(c)  # (the prange index is typed uint64)
        _order_rows(x, qt, xt, ci * n // chunks, (ci + 1) * n // chunks)
        _caps_into(x, np.int64(8), bc, br, ci * nb // chunks, (ci + 1) * nb // chunks)
        _caps_into(x, tile, tc, tr, ci * nt // chunks, (ci + 1) * nt // chunks)
    return perm, xt, bc, br, tc, tr


@njit(cache=True, nogil=True)
def _spread_rows(q, qt, order, best, k0, step, cand_a, cand_b):
    """:func:`_spread_angle`'s scan of the blocks of 8 rows ``k0, k0 + step, ...`` of ``order``
    (:func:`_order`): ``(s, nc)``, the smallest ``|dot|`` met and the count of candidate pairs
    written to ``cand_a``/``cand_b`` (``-1`` when, after :func:`_prune_candidates`, they still
    fill more than half of it). Every pair with ``|dot| <= s* + _EVAL`` for any ``s* <= s`` is
    among them, so runs over disjoint blocks, merged, give the candidates of one run over all
    rows. The running minimum starts at ``best`` (:func:`_seed`'s bound).

    A block meets the tiles of columns (:func:`_tile`) from its own on. A (block, tile) is skipped
    when their caps bound every ``|dot|`` in it above the threshold (:func:`_cap_bound`); else it is
    screened in float32 (:func:`_screen8`), a row it flags is screened again over the tile in
    float64 (:func:`_count_near`), and checked pair by pair only if that finds one."""
    n = q.shape[0]
    perm, xt, bc, br, tc, tr = order
    t = qt.view(np.float32)
    y0 = t[0]
    y1 = t[1]
    y2 = t[2]
    y3 = t[3]
    m = tc.shape[0]
    tile = _tile(n)
    nc = np.int64(0)  # a literal 0 would compile _prune_candidates twice (Literal[int])
    for kb in range(k0, (n - 1 + 7) // 8, step):
        a = 8 * kb
        for g in range(a // tile, m):
            T = best + 2.0 * _EVAL + _SCREEN32
            if _cap_bound(bc, br, kb, tc, tr, g) > T:
                continue
            b0 = g * tile
            b1 = min(b0 + tile, n)
            hits = _screen8(y0, y1, y2, y3, a, n, b0, b1, np.float32(T))
            if hits == 0:
                continue
            for r in range(8):
                ar = a + r
                if (hits >> r) & 1 == 0 or ar >= n - 1:
                    continue
                lo = max(b0, ar + 1)
                # many products can sit within the float32 margin (two clusters a half-turn
                # apart): screen the row again in float64 with the old margin first
                if _count_near(xt, xt[0, ar], xt[1, ar], xt[2, ar], xt[3, ar], lo, b1,
                               best + 2.0 * _EVAL) == 0:
                    continue
                for b in range(lo, b1):
                    s = _absdot(xt.T, ar, b)
                    if s <= best + _EVAL:
                        best = min(best, s)
                        if nc == cand_a.shape[0]:
                            nc = _prune_candidates(q, best, cand_a, cand_b, nc)
                            if 2 * nc > cand_a.shape[0]:
                                return best, -1
                        cand_a[nc] = perm[ar]
                        cand_b[nc] = perm[b]
                        nc += 1
    return best, nc


@njit(fastmath=_SCREEN_FLAGS, **LEAF)
def _dots32(y0, y1, y2, y3, a, n, out):
    """``|y_a . y_b|`` in float32 for every ``b < n`` into ``out`` (``inf`` at ``b = a``)."""
    x0 = y0[a]
    x1 = y1[a]
    x2 = y2[a]
    x3 = y3[a]
    v0 = y0[:n]
    v1 = y1[:n]
    v2 = y2[:n]
    v3 = y3[:n]
    for b in range(n):
        out[b] = abs(x0 * v0[b] + x1 * v1[b] + x2 * v2[b] + x3 * v3[b])
    out[a] = np.float32(math.inf)


@njit(**LEAF)
def _argmin_bits(bits, n):
    """Index of the smallest of ``bits[:n]``, the int32 views of non-negative float32s (their
    order as integers is their order as numbers, and integer minima vectorize where float ones,
    without fast-math's no-NaN flag, do not)."""
    m = bits[0]
    for b in range(n):
        v = bits[b]
        m = v if v < m else m
    for b in range(n):
        if bits[b] == m:
            return b
    return 0


@njit(cache=True, nogil=True)
def _seed(xt, qt):
    """An upper bound on the smallest ``|dot|`` over all pairs: the exact ``|dot|`` of each of 8
    rows spread over the order with the row that is nearest orthogonal to it in float32, the
    smallest of the 8 (so that the running minimum starts near its end and few pairs are
    recorded on the way: along a great circle, met in order, it would fall at almost every
    tile). Reads the float32 columns of ``qt`` (:func:`_order`) and uses the free second half of
    its row 0 as scratch."""
    n = xt.shape[1]
    best = math.inf
    if n < 2:
        return best
    t = qt.view(np.float32)
    scratch = t[0, n:2 * n]
    bits = scratch.view(np.int32)
    for k in range(8):
        a = k * (n - 1) // 8
        _dots32(t[0], t[1], t[2], t[3], a, n, scratch)
        b = _argmin_bits(bits, n)
        if b != a:
            best = min(best, abs(xt[0, a] * xt[0, b] + xt[1, a] * xt[1, b]
                                 + xt[2, a] * xt[2, b] + xt[3, a] * xt[3, b]))
    return best


@njit(cache=True, nogil=True)
def _prune_candidates(q, best, cand_a, cand_b, nc):
    """Drop the first ``nc`` candidates that the running minimum ``best`` has left behind
    (``|dot| > best + _EVAL``: the minimum only falls, so none can return); the new count."""
    m = 0
    for c in range(nc):
        if _absdot(q, cand_a[c], cand_b[c]) <= best + _EVAL:
            cand_a[m] = cand_a[c]
            cand_b[m] = cand_b[c]
            m += 1
    return m


@njit(cache=True, nogil=True)
def _spread_value(q, best, cand_a, cand_b, nc):
    """Largest :func:`_dist` among the first ``nc`` candidates with ``|dot| <= best + _EVAL``."""
    val = 0.0
    for c in range(nc):
        if _absdot(q, cand_a[c], cand_b[c]) <= best + _EVAL:
            val = max(val, _dist(q, cand_a[c], cand_b[c], True))
    return val


@njit(cache=True, nogil=True, inline="always")
def _spread_angle_threads(q, qt, chunks):
    """:func:`_spread_angle` with the rows dealt out to ``chunks`` of numba's threads (inside a
    parallel kernel), bit for bit: the same candidate set, so the same largest angle."""
    n = q.shape[0]
    order = _order_threads(q, qt, chunks)
    best0 = _seed(order[1], qt)
    cand_a = np.empty((chunks, n), np.int64)
    cand_b = np.empty((chunks, n), np.int64)
    bests = np.empty(chunks)
    counts = np.empty(chunks, np.int64)
    for c in prange(chunks):
        # np.int64: the prange index is typed uint64, which would compile _spread_rows again
        b, k = _spread_rows(q, qt, order, best0, np.int64(c), chunks, cand_a[c], cand_b[c])
        bests[c] = b
        counts[c] = k
    best = math.inf
    for c in range(chunks):
        if counts[c] < 0:
            return _spread_angle_all(q)
        best = min(best, bests[c])
    val = 0.0
    for c in range(chunks):
        val = max(val, _spread_value(q, best, cand_a[c], cand_b[c], counts[c]))
    return val


@njit(cache=True, nogil=True)
def _spread_angle_all(q):
    """:func:`_spread_angle` without screening or candidate buffer (any number of near-ties)."""
    n = q.shape[0]
    best = math.inf
    for a in range(n - 1):
        for b in range(a + 1, n):
            best = min(best, _absdot(q, a, b))
    val = 0.0
    for a in range(n - 1):
        for b in range(a + 1, n):
            if _absdot(q, a, b) <= best + _EVAL:
                val = max(val, _dist(q, a, b, True))
    return val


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
        _quat(R[i], quat_buf[i])
        idx[i] = i


@njit(cache=True, nogil=True, inline="always")
def errors_env_ws(p, R, offsets, ws):
    """``(e_p, e_R)`` for one env (SPEC 7), scratch ``ws`` from :func:`errors_workspace`."""
    quat_buf, z_buf, rad, idx, keys, q, qt, idx2, pairs = ws
    _points(p, R, offsets, z_buf, quat_buf, idx)
    # `angular` as a run-time value: literal True/False would compile every callee twice
    angular = quat_buf.shape[1] == 4
    return (_diameter_ws(z_buf, not angular, rad, idx, keys, q, qt, idx2),
            _diameter_ws(quat_buf, angular, rad, idx, keys, q, qt, idx2))


@njit(cache=True, nogil=True, inline="always")
def _fold_ratio(x, a, b):
    """``dm / dp`` of :func:`_fold`, the floating-point values :func:`_dist` takes the angle
    ``4 atan2(sqrt dm, sqrt dp)`` of, which increases with it."""
    dm, dp = _fold(x, a, b)
    return dm / dp  # dp = 2 + 2 |q_a . q_b| >= 2 for unit quaternions


@njit(**LEAF)
def _angle_all_pairs(x, n, ratios):
    """Largest :func:`_dist` (angular) over all pairs of the first ``n`` quaternion rows of
    ``x``, any cloud: the pairs whose :func:`_fold_ratio` is within ``_EVAL`` of the largest are
    evaluated exactly (a relative ``_EVAL`` in the ratio moves the angle by far more than
    rounding, so no other pair can hold the maximum). ``ratios``: scratch, one per pair."""
    best = 0.0
    t = 0
    for a in range(n - 1):
        for b in range(a + 1, n):
            k = _fold_ratio(x, a, b)
            ratios[t] = k
            t += 1
            if k > best:
                best = k
    thr = (1.0 - _EVAL) * best
    val = 0.0
    t = 0
    for a in range(n - 1):
        for b in range(a + 1, n):
            if ratios[t] >= thr:
                d = _dist(x, a, b, True)
                if d > val:
                    val = d
            t += 1
    return val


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
    euclidean = z_buf.shape[1] == 3  # True, as a run-time bool: the full kernel's type
    return _all_pairs(z_buf, idx, n, not euclidean), _angle_all_pairs(quat_buf, n, pairs)


@njit(cache=True, nogil=True, inline="always")
def errors_env_threads(p, R, offsets, ws, chunks):
    """:func:`errors_env_ws` on numba's threads (inside a parallel kernel), bit for bit: ``e_p``
    on one thread while another finds the attitudes' quaternions and, for a compact cloud,
    their diameter (each with its own scratch: ``qt``'s rows and ``idx2`` serve the second);
    a spread cloud's search is then split between ``chunks`` threads
    (:func:`_spread_angle_threads`)."""
    quat_buf, z_buf, rad, idx, keys, q, qt, idx2, pairs = ws
    n = p.shape[0]
    angular = quat_buf.shape[1] == 4  # (as in errors_env_ws)
    out = np.zeros(2)
    compact = np.ones(1, np.bool_)
    for c in prange(2):
        if c == 0:
            for i in range(n):
                for k in range(3):
                    z_buf[i, k] = p[i, k] + offsets[i, k]
            out[0] = _diameter_ws(z_buf, not angular, rad, idx, keys, q, qt, idx2)
        else:
            for i in range(n):
                _quat(R[i], quat_buf[i])
            if n >= 2:
                # as _diameter_ws goes on after its own _align
                compact[0] = _align(quat_buf, q)
                if compact[0]:
                    out[1] = _pruned(q, angular, qt[0], idx2, qt[1])
    if n >= 2 and not compact[0]:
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
