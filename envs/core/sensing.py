"""What each body senses, and its share of the potential, for one env (SPEC 4, 6; layout.py).

One pass over a body's graph neighbours, nearby bodies and obstacles writes its observation row
(float32, in the layout of :mod:`envs.core.layout`), its share ``V_i`` with each ``U`` capped at
``u_cap``, its clearance (distance minus ``r`` to the nearest body, when ``collisions``, or
obstacle surface; capped at ``sensing_radius - r``), and whether it collides.

Nearby bodies come from :mod:`envs.core.neighbours` (all pairs, or a cell grid from 48 bodies on);
``V_i`` adds their ``U`` terms in the search's order, so the two paths may differ in the last bits
of ``V_i`` and nowhere else (every other output is order-independent).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from . import LEAF
from .layout import NEARBY_FIELDS, NEIGHBOUR_FIELDS, OBSTACLE_FIELDS, REFERENCE_FIELDS
from .neighbours import scan, search_structure, visit
from .potentials import avoidance_1

# Field widths of layout.py's blocks, repeated here because numba kernels cannot read dataclasses;
# checked against the published layout at import.
OFF_NBR = 6  # the reference motion comes first
NBR_W = 14
NEAR_W = 4
OBS_W = 4
if (OFF_NBR, NBR_W, NEAR_W, OBS_W) != (sum(size for _, size in REFERENCE_FIELDS),) + tuple(
        sum(size for _, size in f) for f in (NEIGHBOUR_FIELDS, NEARBY_FIELDS, OBSTACLE_FIELDS)):
    raise ImportError("envs.core.sensing: field widths disagree with envs.core.layout")


@njit(**LEAF)
def _insert(keys, idx, count, k, key, j):
    """Insert (key, j) into the ascending top-``k`` list; ties broken by smaller ``j``."""
    if count == k and (key > keys[k - 1] or (key == keys[k - 1] and j > idx[k - 1])):
        return count
    pos = count if count < k else k - 1
    while pos > 0 and (keys[pos - 1] > key or (keys[pos - 1] == key and idx[pos - 1] > j)):
        if pos < k:
            keys[pos] = keys[pos - 1]
            idx[pos] = idx[pos - 1]
        pos -= 1
    keys[pos] = key
    idx[pos] = j
    return count + 1 if count < k else k


@njit(**LEAF)
def _count_below(x, m, t):
    c = 0
    for q in range(m):
        c += x[q] < t
    return c


@njit(**LEAF)
def _k_nearest(buf_j, buf_d2, c, k, S2, sel_j, sel_d2, rank, top_d, top_j):
    """The ``k`` smallest ``(d^2, j)`` of the ``c`` candidates into ``top_d``/``top_j``,
    ascending (ties by smaller ``j``); returns how many (``min(c, k)``).

    If at least ``k`` candidates lie within a radius, the ``k`` nearest are among them: the radius
    starts where about ``1.1 k`` candidates (within a factor 1.2) are expected for a uniform
    density in the sensing ball, and grows until it holds ``k``. The few inside are then ranked
    by counting, branch-free, on ``d^2`` alone unless two are equal (or inserted one by one when
    many). The radius only decides how many are ranked, never the result. ``sel_j``,
    ``sel_d2``, ``rank``: scratch of ``c + 7`` entries."""
    if k == 0:
        return 0
    thr = math.inf
    if c > k:
        # f near (1.1 k / c)^(2/3), within 1.12x: a ladder of powers of 1.26, not pow (~12 ns
        # a body at 1,000 bodies), as f does not change the result
        x = 1.1 * k / c
        x2 = 1.41 * x * x
        f = 1.0
        while f * f * f > x2:
            f *= 0.7937
        while f < 1.0:
            if _count_below(buf_d2, c, f * S2) >= k:
                thr = f * S2
                break
            f *= 1.26  # 1.41 times the volume
    m = 0
    for q in range(c):
        sel_j[m] = buf_j[q]
        sel_d2[m] = buf_d2[q]
        m += buf_d2[q] < thr
    if m <= 32:
        # q's rank = how many (d^2, j) precede it, counted over the entries padded to whole
        # vectors of 8 with ones that precede none, and q written to its slot at once. Without
        # ties in d^2 the ranks are 0..m-1 and sum to m(m-1)/2; a tie gives its group one rank,
        # so a smaller sum: then rank again, ties by j, into ``rank`` and write the slots anew
        # (one reduction per q, not a row of counts updated per entry: measured 120 -> 75 ns a
        # call at 9 candidates, 230 -> 150 at 45)
        mp = (m + 7) // 8 * 8
        for t in range(m, mp):
            sel_d2[t] = math.inf
            sel_j[t] = 1 << 62
        tot = 0
        for q in range(m):
            dq = sel_d2[q]
            rk = 0
            for t in range(mp):
                rk += sel_d2[t] < dq
            tot += rk
            if rk < k:
                top_d[rk] = dq
                top_j[rk] = sel_j[q]
        if tot != m * (m - 1) // 2:
            for q in range(mp):
                rank[q] = 0
            for t in range(m):
                dt = sel_d2[t]
                jt = sel_j[t]
                for q in range(mp):
                    rank[q] += (dt < sel_d2[q]) | ((dt == sel_d2[q]) & (jt < sel_j[q]))
            for q in range(m):
                rk = rank[q]
                if rk < k:
                    top_d[rk] = sel_d2[q]
                    top_j[rk] = sel_j[q]
        return min(m, k)
    cnt = np.int64(0)  # not 0: a literal passed on compiles the callee again, as Literal[int](0)
    for q in range(m):
        d2q = sel_d2[q]
        # the top-k test of _insert, inline: most candidates are not among the k nearest
        if cnt < k or d2q < top_d[cnt - 1] or (d2q == top_d[cnt - 1] and sel_j[q] < top_j[cnt - 1]):
            cnt = _insert(top_d, top_j, cnt, k, d2q, sel_j[q])
    return cnt


@njit(**LEAF)
def _sort_hinted(buf_j, c, d2, order, top_d, top_j):
    """SPEC 4's nearby slots when every one of the ``c`` candidates ``buf_j`` is kept (``c <=
    k``; all-pairs, so body ``j``'s ``d^2`` is ``d2[j]``): into ``top_d``/``top_j``, sorted as
    :func:`_k_nearest` sorts (by ``d^2``, ties by smaller ``j``), by insertion from
    ``order[1:1 + order[0]]``, the order of the step before, when it holds the same bodies (a
    mask of up to 64), else from index order. Bodies move little in a step, so the order is
    mostly sorted already: about one compare a body instead of a rank count. ``order`` is
    written when it changed. Returns ``c``."""
    one = np.int64(1)
    mask = np.int64(0)
    for q in range(c):
        mask |= one << buf_j[q]
    h = order[0]
    held = np.int64(0)
    for s in range(h):
        held |= one << order[1 + s]
    same = held == mask and h == c
    for s in range(c):
        j = order[1 + s] if same else buf_j[s]
        top_j[s] = j
        top_d[s] = d2[j]
    moved = False
    for s in range(1, c):
        d = top_d[s]
        j = top_j[s]
        u = s
        while u > 0 and (top_d[u - 1] > d or (top_d[u - 1] == d and top_j[u - 1] > j)):
            top_d[u] = top_d[u - 1]
            top_j[u] = top_j[u - 1]
            u -= 1
        if u != s:
            top_d[u] = d
            top_j[u] = j
            moved = True
    if moved or not same:
        for s in range(c):
            order[1 + s] = top_j[s]
        order[0] = c
    return c


def sense_workspace(n, k_near, k_obs):
    """Scratch arrays of :func:`sense_env_ws` for ``n`` bodies (reusable across envs), carved
    from one float and one int buffer (two allocations instead of fourteen)."""
    kn = max(k_near, 1)
    ko = max(k_obs, 1)
    s = n + 8  # _k_nearest pads its selection to whole vectors of 8
    a = n + s + kn + ko
    f = np.empty(a + 4 * n)
    i = np.zeros(a + 18 + 2 * n + s, np.int64)
    return (i[:n], f[:n],  # buf_j, buf_d2: a body's candidates
            i[n:n + s], f[n:n + s],  # sel_j, sel_d2: those inside the k-nearest radius
            i[a + 18 + 2 * n:],  # rank: their ranks
            f[n + s:n + s + kn], i[n + s:n + s + kn],  # top_d, top_j: the k nearest
            f[n + s + kn:a], i[n + s + kn:a],  # otop_d, otop_j: the nearest obstacles
            i[a:a + 9], i[a + 9:a + 18],  # lo, hi: the 9 windows of the grid
            f[a:a + 3 * n].reshape((3, n)), i[a + 18:a + 18 + n],  # a cell's load: nb, nid,
            i[a + 18 + n:a + 18 + 2 * n],  # npos,
            f[a + 3 * n:])  # and scan's squared distances


sense_workspace_jit = njit(cache=True, nogil=True)(sense_workspace)


@njit(cache=True, nogil=True, inline="always")
def graph_share(i, p, R, offsets, indptr, nbr, wts, v_c, w_c, c_att, obs):
    """Body ``i``'s observation row zeroed, then its reference motion and graph-neighbour block
    written; returns its graph share of ``V_i``, the offset disagreement and relative attitude
    terms of SPEC 6 (the avoidance terms are added after it, in :func:`sense_env_ws`)."""
    # entries of R and obs, not row views: a view per body costs two atomic reference counts
    # (envs.core.LEAF)
    for q in range(obs.shape[1]):
        obs[i, q] = 0.0
    # reference motion in the body frame
    for a in range(3):
        obs[i, a] = R[i, 0, a] * v_c[0] + R[i, 1, a] * v_c[1] + R[i, 2, a] * v_c[2]
        obs[i, 3 + a] = w_c[a]
    Vi = 0.0
    zi0 = p[i, 0] + offsets[i, 0]
    zi1 = p[i, 1] + offsets[i, 1]
    zi2 = p[i, 2] + offsets[i, 2]
    for s in range(indptr[i + 1] - indptr[i]):
        e = indptr[i] + s
        j = nbr[e]
        w = wts[e]
        d0 = p[j, 0] + offsets[j, 0] - zi0
        d1 = p[j, 1] + offsets[j, 1] - zi1
        d2 = p[j, 2] + offsets[j, 2] - zi2
        base = OFF_NBR + NBR_W * s
        tr = 0.0
        for a in range(3):
            obs[i, base + a] = R[i, 0, a] * d0 + R[i, 1, a] * d1 + R[i, 2, a] * d2
            for b in range(3):
                m = R[i, 0, a] * R[j, 0, b] + R[i, 1, a] * R[j, 1, b] + R[i, 2, a] * R[j, 2, b]
                obs[i, base + 3 + 3 * a + b] = m
                if a == b:
                    tr += m
        obs[i, base + 12] = w
        obs[i, base + 13] = 1.0
        Vi += 0.5 * w * (d0 * d0 + d1 * d1 + d2 * d2) + 0.5 * c_att * w * 0.5 * (3.0 - tr)
    return Vi


@njit(cache=True, nogil=True, inline="always")
def graph_shares(p, R, offsets, indptr, nbr, wts, v_c, w_c, c_att, obs, V, i0, i1):
    """:func:`graph_share` of bodies ``i0 <= i < i1`` into ``V``, in index order: the first pass
    of the grid path (``graph_done``). Graph neighbours are close in index (a ring, a grid)
    rather than in space, so this order reads their poses from cache: at 100,000 bodies,
    visiting them in the search's cell order cost ~0.9 us a body more."""
    for i in range(i0, i1):
        V[i] = graph_share(i, p, R, offsets, indptr, nbr, wts, v_c, w_c, c_att, obs)


@njit(cache=True, nogil=True)
def sense_env(p, R, offsets, indptr, nbr, wts, centres, radii, v_c, w_c,
              r, R_avoid, S, c_att, u_cap, collisions, k_near, k_obs, max_deg,
              obs, V, clear, hit, force_grid):
    """Fill ``obs`` (n, D), ``V`` (n,), ``clear`` (n,), ``hit`` (n,) for one env's poses (in two
    passes, as the grid path of the batch kernels does)."""
    n = p.shape[0]
    # the graph shares pass between the two in float64 whatever V's type, so V is rounded once
    Vw = np.empty(n)
    graph_shares(p, R, offsets, indptr, nbr, wts, v_c, w_c, c_att, obs, Vw, np.int64(0), n)
    sense_env_ws(p, R, offsets, indptr, nbr, wts, centres, radii, v_c, w_c, r, R_avoid, S, c_att,
                 u_cap, collisions, k_near, k_obs, max_deg, obs, Vw, clear, hit,
                 search_structure(p, S, force_grid), visit, np.int64(0), n,
                 sense_workspace_jit(n, k_near, k_obs), True, np.empty((0, 0), np.int64))
    for i in range(n):
        V[i] = Vw[i]


@njit(cache=True, nogil=True, inline="always")
def sense_env_ws(p, R, offsets, indptr, nbr, wts, centres, radii, v_c, w_c,
                 r, R_avoid, S, c_att, u_cap, collisions, k_near, k_obs, max_deg,
                 obs, V, clear, hit, grid, visitor, pos0, pos1, ws, graph_done, order):
    """:func:`sense_env` for the bodies at search positions ``pos0 <= pos < pos1``, with ``grid``
    from :func:`~envs.core.neighbours.search_structure` (radius ``S``), ``visitor``
    :func:`~envs.core.neighbours.visit` (or ``visit_all_pairs`` on the all-pairs marker) and
    scratch ``ws`` from :func:`sense_workspace`. ``graph_done``: :func:`graph_shares` has
    written these bodies' graph blocks and shares (into ``obs`` and ``V``, float64 so the share
    passes unrounded); else each body's are written here, before its avoidance terms (the same
    sums in the same order, either way).

    Bodies are visited in the order of the neighbour search (sorted by cell on the grid path, so
    each cell's 27-cell neighbourhood is loaded once); each body's outputs depend on its own
    candidates only, so neither the visiting order nor a split of the positions between threads
    (each with its own ``ws``) changes anything.

    ``order`` (n, 1 + k_near) int64: on the all-pairs search, each body's nearby slots' bodies
    of its last sensing (``order[i, 1:1 + order[i, 0]]``, when it kept every candidate; else
    ``order[i, 0] = 0``), from which :func:`_sort_hinted` sorts instead of ranking; read and
    written here only, and only a starting order: any content of these bodies gives the same
    slots. ``(0, 0)``: not kept (the grid path). One array, not two: a 31st argument would
    have Python pass the call's arguments as ``*args``, which numba does not inline."""
    K = centres.shape[0]
    r2 = r * r
    R2 = R_avoid * R_avoid
    S2 = S * S
    off_near = OFF_NBR + NBR_W * max_deg
    off_obs = off_near + NEAR_W * k_near
    (buf_j, buf_d2, sel_j, sel_d2, rank, top_d, top_j, otop_d, otop_j, lo, hi, nb, nid, npos,
     d2w) = ws
    # the all-pairs search keeps a body's nearby order between steps (``order``, below)
    hinted = grid[0].shape[0] == 0 and order.shape[0] == p.shape[0] and \
        order.shape[1] > k_near
    loaded = np.int64(0)  # (as in _k_nearest)
    for pos in range(pos0, pos1):
        i, loaded = visitor(pos, pos0, p, grid, lo, hi, nb, nid, npos, loaded)
        c = scan(nb, nid, npos, loaded, p[i, 0], p[i, 1], p[i, 2], pos, S2, d2w, buf_j, buf_d2)
        Vi = V[i] if graph_done else graph_share(i, p, R, offsets, indptr, nbr, wts, v_c, w_c,
                                                 c_att, obs)
        # nearby bodies: avoidance (SPEC 4, 6), clearance, nearest-first slots
        ci = S - r
        hit_i = False
        if collisions:
            # U = 0 beyond R, and adding 0.0 to V_i (never -0.0) changes no bit: only the
            # candidates inside R are summed, in their order, listed first without a branch
            # (about one in eight is inside: a branch per candidate mispredicts)
            nr = 0
            for q in range(c):
                rank[nr] = q
                nr += buf_d2[q] < R2
            for t in range(nr):
                d2q = buf_d2[rank[t]]
                u = avoidance_1(d2q, r2, R2)
                Vi += 0.25 * (u_cap if u_cap < u else u)  # min(u, u_cap), inline (below)
                if d2q <= r2:
                    hit_i = True
        if hinted and c <= k_near:
            cnt = _sort_hinted(buf_j, c, d2w, order[i], top_d, top_j)
        else:
            cnt = _k_nearest(buf_j, buf_d2, c, k_near, S2, sel_j, sel_d2, rank, top_d, top_j)
            if hinted and order[i, 0] != 0:
                order[i, 0] = 0
        if collisions and c > 0:
            # bodies that may coincide (collisions off) are no obstacle to each other. The
            # nearest's d^2 is the smallest (top_d[0]). sqrt and "- r" are monotone:
            # sqrt(min d^2) - r is the min of sqrt(d^2) - r
            if cnt > 0:
                min_d2 = top_d[0]
            else:  # no nearby slots (k_near = 0): a pass
                min_d2 = math.inf
                for q in range(c):
                    min_d2 = buf_d2[q] if buf_d2[q] < min_d2 else min_d2
            dq = math.sqrt(min_d2) - r
            if dq < ci:
                ci = dq
        for s in range(cnt):
            j = top_j[s]
            d0 = p[j, 0] - p[i, 0]
            d1 = p[j, 1] - p[i, 1]
            d2 = p[j, 2] - p[i, 2]
            base = off_near + NEAR_W * s
            for a in range(3):
                obs[i, base + a] = R[i, 0, a] * d0 + R[i, 1, a] * d1 + R[i, 2, a] * d2
            obs[i, base + 3] = 1.0
        # obstacles: closest surface point pt_ik (SPEC 4)
        cnt = np.int64(0)
        for k in range(K):
            e0 = p[i, 0] - centres[k, 0]
            e1 = p[i, 1] - centres[k, 1]
            e2 = p[i, 2] - centres[k, 2]
            dist = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
            ds = dist - radii[k]  # signed distance to the surface
            if ds <= r:
                hit_i = True
                Vi += 0.5 * u_cap
            else:
                u = avoidance_1(ds * ds, r2, R2)
                Vi += 0.5 * (u_cap if u_cap < u else u)
            if ds - r < ci:
                ci = ds - r
            if k_obs > 0 and ds < S:
                cnt = _insert(otop_d, otop_j, cnt, k_obs, ds, k)
        for s in range(cnt):
            k = otop_j[s]
            e0 = centres[k, 0] - p[i, 0]
            e1 = centres[k, 1] - p[i, 1]
            e2 = centres[k, 2] - p[i, 2]
            dist = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
            f = 1.0 - radii[k] / dist if dist > 0.0 else 0.0  # pt - p = (1 - mu)(o - p)
            base = off_obs + OBS_W * s
            for a in range(3):
                obs[i, base + a] = f * (R[i, 0, a] * e0 + R[i, 1, a] * e1 + R[i, 2, a] * e2)
            obs[i, base + 3] = 1.0
        V[i] = Vi
        clear[i] = ci
        hit[i] = hit_i
