"""The exact ``e_R`` (SPEC 7) of a *spread* attitude cloud (some rotation angle above
``pi/2 - 0.02``, typical under random actions: the largest is then close to pi), for
:mod:`envs.core.metrics`.

The angle of a pair is ``2 acos(|q_a . q_b|)``, so the search finds the smallest ``|q_a . q_b|``
over all pairs: a vectorized float32 screen of blocks of 8 rows against tiles of columns, then
an exact look at the few rows and tiles it flags (:func:`_spread_angle`, ~0.14 ns a pair). From
``_ORDER_MIN`` attitudes they are visited in a k-d tree's order (built on the threads of a
parallel kernel, :func:`_order_threads`), where a block and a tile whose caps keep every product
away from the smallest are skipped (37 % of them screened at 100,000 uniform attitudes). Still
O(n^2). Clouds with many near-ties (a great circle, two clusters a half-turn apart) are kept near
that cost by a seeded running minimum, a float64 second screen and pruned candidates; only exact
ties beyond half of the candidate buffer fall back to every pair (:func:`_spread_angle_all`, also
the reference the tests compare against). The screens keep margins (``_SCREEN32``, ``_EVAL``)
far above rounding, so the result is the every-pair maximum of :func:`_dist` bit for bit.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from . import LEAF
from .pair_distance import _EVAL, _dist

# The spread search screens pairs in float32: components rounded to float32, then four products
# and three sums, move a dot product of unit quaternions by at most ~6 * 2^-24 = 3.6e-7 (and
# fastmath's reordering by no more); the screen's margin is ten times that.
_SCREEN32 = 4e-6
# Columns per screened tile: a tile flagged by the screen is checked exactly, row by row.
_TILE = 256
_TILE_ORDERED = 128  # smaller tiles have smaller caps
# In the k-d order a tile that a block cannot skip is screened only over its runs of _SUB
# columns that the block cannot skip either (caps of their own; at 10,000 attitudes after random
# steps, 29M pairs screened -> 17M)
_SUB = 32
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
    centres, block radii, tile centres, tile radii, sub-tile centres, sub-tile radii)`` (``xt`` =
    ``q[perm]`` transposed, (4, n); :func:`_caps` of the runs of 8, of :func:`_tile` and of
    ``_SUB``), and ``xt`` in float32 into the first
    ``n`` columns of ``qt`` (4, n) viewed as float32 (4, 2n). From ``_ORDER_MIN`` attitudes the
    order is a k-d tree's (:func:`_kd_build`), so that the runs are compact; below it, the index
    order with caps of infinite radius (no tile is skipped) about ``(1, 0, 0, 0)``."""
    n = q.shape[0]
    perm = np.arange(n)
    tile = _tile(n)
    xt = np.empty((4, n))
    if n < _ORDER_MIN:
        # in index order no cap is compact: every tile is screened, so none is computed (they
        # took 12 of the 14 us of this function at 1,000 attitudes)
        _order_rows(q, qt, xt, np.int64(0), n)
        nb = (n + 7) // 8
        nt = (n + tile - 1) // tile
        bc = np.zeros((nb, 4))
        tc = np.zeros((nt, 4))
        bc[:, 0] = 1.0
        tc[:, 0] = 1.0
        sc = np.zeros((0, 4))  # not read below _ORDER_MIN
        return (perm, xt, bc, np.full(nb, math.inf), tc, np.full(nt, math.inf), sc,
                np.empty(0))
    x = q.copy()
    # np.int64: literals would compile _kd_build, _caps and _select once more (Literal[int])
    _kd_build(perm, x, tile, np.int64(0), n)
    _order_rows(x, qt, xt, np.int64(0), n)
    bc, br = _caps(x, np.int64(8))
    tc, tr = _caps(x, tile)
    sc, sr = _caps(x, np.int64(_SUB))
    return perm, xt, bc, br, tc, tr, sc, sr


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
    ns = (n + _SUB - 1) // _SUB
    sc = np.empty((ns, 4))
    sr = np.empty(ns)
    for c in prange(chunks):
        ci = np.int64(c)  # (the prange index is typed uint64)
        _order_rows(x, qt, xt, ci * n // chunks, (ci + 1) * n // chunks)
        _caps_into(x, np.int64(8), bc, br, ci * nb // chunks, (ci + 1) * nb // chunks)
        _caps_into(x, tile, tc, tr, ci * nt // chunks, (ci + 1) * nt // chunks)
        _caps_into(x, np.int64(_SUB), sc, sr, ci * ns // chunks, (ci + 1) * ns // chunks)
    return perm, xt, bc, br, tc, tr, sc, sr


@njit(cache=True, nogil=True)
def _spread_rows(q, qt, order, best, k0, step, cand_a, cand_b):
    """:func:`_spread_angle`'s scan of the blocks of 8 rows ``k0, k0 + step, ...`` of ``order``
    (:func:`_order`): ``(s, nc)``, the smallest ``|dot|`` met and the count of candidate pairs
    written to ``cand_a``/``cand_b`` (``-1`` when, after :func:`_prune_candidates`, they still
    fill more than half of it). Every pair with ``|dot| <= s* + _EVAL`` for any ``s* <= s`` is
    among them, so runs over disjoint blocks, merged, give the candidates of one run over all
    rows. The running minimum starts at ``best`` (:func:`_seed`'s bound).

    A block meets the tiles of columns (:func:`_tile`) from its own on. A (block, tile) is skipped
    when their caps bound every ``|dot|`` in it above the threshold (:func:`_cap_bound`), and in
    the k-d order so is each run of ``_SUB`` columns of a tile that is not; the rest is screened
    in float32 (:func:`_screen8`) over runs of unskipped columns, a row it flags is screened
    again over the run in float64 (:func:`_count_near`), and checked pair by pair only if that
    finds one. A skipped pair has ``|dot|`` above the threshold, which only falls, so every pair
    within ``s* + _EVAL`` of the smallest ``s*`` is still recorded, and the value is the same
    (the order of the visits, and so the running minimum and what else is recorded, may
    differ)."""
    n = q.shape[0]
    perm, xt, bc, br, tc, tr, sc, sr = order
    t = qt.view(np.float32)
    y0 = t[0]
    y1 = t[1]
    y2 = t[2]
    y3 = t[3]
    m = tc.shape[0]
    tile = _tile(n)
    fine = sr.shape[0] > 0
    nc = np.int64(0)  # a literal 0 would compile _prune_candidates twice (Literal[int])
    for kb in range(k0, (n - 1 + 7) // 8, step):
        a = 8 * kb
        for g in range(a // tile, m):
            T = best + 2.0 * _EVAL + _SCREEN32
            if _cap_bound(bc, br, kb, tc, tr, g) > T:
                continue
            # the block's own tile from the block on: the pairs before it are another block's
            # (a fifth of the pairs screened at 1,000 attitudes)
            b0 = max(g * tile, a)
            b1 = min(g * tile + tile, n)
            s0 = b0
            while s0 < b1:
                s1 = b1
                if fine:  # the next run of sub-tiles the block cannot skip
                    while s0 < b1 and _cap_bound(bc, br, kb, sc, sr, s0 // _SUB) > T:
                        s0 = (s0 // _SUB + 1) * _SUB
                    s1 = s0
                    # "not >", not "<=": a NaN bound (a NaN attitude) is not skipped, and the run
                    # then holds at least the sub-tile at s0, so the loop moves on
                    while s1 < b1 and not _cap_bound(bc, br, kb, sc, sr, s1 // _SUB) > T:
                        s1 = (s1 // _SUB + 1) * _SUB
                    s1 = min(s1, b1)
                    if s0 >= b1:
                        break
                c0 = s0  # this run is columns c0 <= b < c1; the next starts at c1
                c1 = s1
                s0 = s1
                hits = _screen8(y0, y1, y2, y3, a, n, c0, c1, np.float32(T))
                if hits == 0:
                    continue
                for r in range(8):
                    ar = a + r
                    if (hits >> r) & 1 == 0 or ar >= n - 1:
                        continue
                    lo = max(c0, ar + 1)
                    # many products can sit within the float32 margin (two clusters a
                    # half-turn apart): screen the row again in float64 with the old margin
                    # first
                    if lo >= c1 or _count_near(xt, xt[0, ar], xt[1, ar], xt[2, ar], xt[3, ar],
                                               lo, c1, best + 2.0 * _EVAL) == 0:
                        continue
                    for b in range(lo, c1):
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
