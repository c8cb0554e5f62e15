"""Fixed-radius neighbour search for one env's bodies: all pairs for few bodies, a cell grid beyond.

Both paths return the same candidates (every ``j != i`` with ``|p_j - p_i|^2 < radius^2``, the
squared distance computed as ``sum_k (p_jk - p_ik)^2``), only in a different order; consumers that
rank them break ties by index, so results do not depend on which path ran. All pairs lists them by
index; the grid by cell (cells in lexicographic order), then by index.

The grid has cell edge ``radius`` and one empty cell of padding on every side, so the 27 cells
around any occupied cell exist and form 9 columns of 3 cells that are contiguous in key order:
a body's candidates are 9 windows of the cell-sorted body list. :func:`sweep_windows` moves the 9
windows monotonically while a caller visits the bodies in sorted order (no search per cell),
:func:`load_cell` copies the windows' bodies once per cell and :func:`scan` checks them for each
body of the cell.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from . import LEAF

# Below this many bodies checking all pairs beats building a grid (measured on the crowd
# scenario's dense start: the grid costs 5-10% more per step at 16-40 bodies, break-even near 48).
GRID_MIN_BODIES = 48
# Cells per axis beyond which linear cell keys could overflow int64: wider cells (build_grid).
_MAX_CELLS_AXIS = 1 << 20
# Sort by counting when the padded grid has at most this many cells per body, else by radix.
_COUNTING_CELLS_PER_BODY = 8
_RADIX_BITS = 11


@njit(cache=True, nogil=True)
def radix_argsort(keys):
    """Stable argsort of non-negative int64 ``keys`` (LSD radix, 11-bit digits). Hand-written
    because numba's ``np.argsort`` costs a second of compile time per kind, and a stable order
    is what the grid needs."""
    n = keys.shape[0]
    order = np.arange(n)
    if n < 2:
        return order
    top = 0
    for a in range(n):
        top = max(top, keys[a])
    tmp = np.empty(n, np.int64)
    count = np.empty((1 << _RADIX_BITS) + 1, np.int64)
    mask = (1 << _RADIX_BITS) - 1
    shift = 0
    while shift < 63 and (top >> shift) > 0:
        count[:] = 0
        for a in range(n):
            count[((keys[order[a]] >> shift) & mask) + 1] += 1
        for d in range(1 << _RADIX_BITS):
            count[d + 1] += count[d]
        for a in range(n):
            d = (keys[order[a]] >> shift) & mask
            tmp[count[d]] = order[a]
            count[d] += 1
        order, tmp = tmp, order
        shift += _RADIX_BITS
    return order


@njit(cache=True, nogil=True)
def build_grid(p, radius):
    """Bodies sorted by cell (edge ``radius``, stable in index): ``(order, keys, rank, dims, ps)``.

    ``order[a]`` is the body at sorted position ``a``, ``keys[a]`` its cell key, ``rank`` the
    inverse of ``order``, ``dims`` the padded cells per axis, ``ps[a]`` its position. Bodies
    spread over more than ``_MAX_CELLS_AXIS - 2`` edges on an axis get larger cells (edge
    ``extent / (_MAX_CELLS_AXIS - 2)``): a cell at least ``radius`` wide still holds every body
    within ``radius`` in its 27-cell block, so only the cost changes (the all-pairs fallback
    this replaces took 15 s a step at 100,000 bodies). ``order`` is empty when a coordinate is
    not finite or the cells cannot be keyed in 63 bits (then callers check all pairs)."""
    n = p.shape[0]
    cell = np.empty((n, 3), dtype=np.int64)
    lo = np.empty(3, dtype=np.int64)
    hi = np.empty(3, dtype=np.int64)
    for k in range(3):
        lo[k] = 1 << 62
        hi[k] = -(1 << 62)
    e = np.empty(0, np.int64)
    dims = np.empty(3, dtype=np.int64)
    edge = radius
    for k in range(3):
        pmin = math.inf
        pmax = -math.inf
        for i in range(n):
            pmin = min(pmin, p[i, k])
            pmax = max(pmax, p[i, k])
        if n and math.isfinite(pmax - pmin) and \
                np.floor(pmax / edge) - np.floor(pmin / edge) + 1.0 > _MAX_CELLS_AXIS:
            edge = max(edge, (pmax - pmin) / (_MAX_CELLS_AXIS - 2))
    for i in range(n):
        for k in range(3):
            f = np.floor(p[i, k] / edge)  # a float (math.floor is an int in numba)
            if not abs(f) < 2.0**62:  # also NaN: no int64 cell, check all pairs instead
                return (e, e, e, dims, np.empty((0, 3)))
            c = int(f)
            cell[i, k] = c
            if c < lo[k]:
                lo[k] = c
            if c > hi[k]:
                hi[k] = c
    for k in range(3):
        if hi[k] - lo[k] + 1 > _MAX_CELLS_AXIS:
            return (e, e, e, dims, np.empty((0, 3)))
        dims[k] = hi[k] - lo[k] + 3
    raw = np.empty(n, dtype=np.int64)
    for i in range(n):
        raw[i] = ((cell[i, 0] - lo[0] + 1) * dims[1] + cell[i, 1] - lo[1] + 1) * dims[2] \
            + cell[i, 2] - lo[2] + 1
    ncells = dims[0] * dims[1] * dims[2]
    order = np.empty(n, dtype=np.int64)
    if ncells <= _COUNTING_CELLS_PER_BODY * n + 64:
        start = np.zeros(ncells + 1, dtype=np.int64)
        for i in range(n):
            start[raw[i] + 1] += 1
        for c in range(ncells):
            start[c + 1] += start[c]
        for i in range(n):  # ascending i: stable, as a merge sort
            order[start[raw[i]]] = i
            start[raw[i]] += 1
    else:
        srt = radix_argsort(raw)
        for a in range(n):  # element copy: an array assignment compiles a shape check
            order[a] = srt[a]
    keys = np.empty(n, dtype=np.int64)
    rank = np.empty(n, dtype=np.int64)
    ps = np.empty((n, 3))
    for a in range(n):
        i = order[a]
        keys[a] = raw[i]
        rank[i] = a
        for k in range(3):
            ps[a, k] = p[i, k]
    return order, keys, rank, dims, ps


@njit(**LEAF)
def _window_key(key, dims, w):
    """Smallest key of column ``w`` (0..8, ``(ox, oy)`` lexicographic) around cell ``key``."""
    ox = w // 3 - 1
    oy = w % 3 - 1
    return key + (ox * dims[1] + oy) * dims[2] - 1


@njit(**LEAF)
def sweep_windows(keys, dims, a, lo, hi):
    """Advance the windows ``[lo[w], hi[w])`` to the cell of sorted position ``a``.

    Call with ``lo = hi = 0`` for the first cell, then for the first body of each later cell in
    sorted order: the windows only move forward, so a sweep costs O(n) in all."""
    n = keys.shape[0]
    key = keys[a]
    for w in range(9):
        k0 = _window_key(key, dims, w)
        x = lo[w]
        while x < n and keys[x] < k0:
            x += 1
        lo[w] = x
        y = max(hi[w], x)
        while y < n and keys[y] < k0 + 3:
            y += 1
        hi[w] = y


@njit(**LEAF)
def search_windows(keys, dims, a, lo, hi):
    """The windows of the cell of sorted position ``a`` by binary search (one-off queries)."""
    key = keys[a]
    for w in range(9):
        k0 = _window_key(key, dims, w)
        lo[w] = np.searchsorted(keys, k0)
        hi[w] = np.searchsorted(keys, k0 + 3)


@njit(**LEAF)
def load_cell(ps, order, lo, hi, nb, nid, npos):
    """Copy the bodies of the windows (positions into ``nb`` (3, n), indices into ``nid``, sorted
    positions into ``npos``), in window order; return their count. Done once per cell, it makes
    every body's :func:`scan` of its cell a contiguous, vectorizable loop."""
    m = 0
    for w in range(9):
        for b in range(lo[w], hi[w]):
            nb[0, m] = ps[b, 0]
            nb[1, m] = ps[b, 1]
            nb[2, m] = ps[b, 2]
            nid[m] = order[b]
            npos[m] = b
            m += 1
    return m


@njit(**LEAF)
def load_all(p, nb, nid, npos):
    """As :func:`load_cell` for every body, in index order (the all-pairs path)."""
    for j in range(p.shape[0]):
        nb[0, j] = p[j, 0]
        nb[1, j] = p[j, 1]
        nb[2, j] = p[j, 2]
        nid[j] = j
        npos[j] = j
    return p.shape[0]


@njit(**LEAF, inline="always")
def scan(nb, nid, npos, m, x0, x1, x2, me, radius2, d2, buf_j, buf_d2):
    """Write the loaded bodies within ``sqrt(radius2)`` of point ``(x0, x1, x2)``, except the one
    loaded as ``me``, into ``buf_j``/``buf_d2`` in load order; return their count. ``d2`` is
    scratch."""
    for t in range(m):
        dx = nb[0, t] - x0
        dy = nb[1, t] - x1
        dz = nb[2, t] - x2
        v = dx * dx + dy * dy + dz * dz
        # "me" is dropped here, in the vectorized loop, not in the scalar one below: measured
        # 80 ns a body less at 1,000 bodies (~218 loaded), the same at 10
        d2[t] = v if npos[t] != me else math.inf
    # not 0: once inlined, a literal start would have numba type the callers' calls on the count
    # (the nearest-k's _count_below) for Literal[int](0) too, and compile them twice
    count = np.int64(0)
    for t in range(m):
        # branch-free compaction: in a dense crowd about one in five loaded bodies is kept
        buf_j[count] = nid[t]
        buf_d2[count] = d2[t]
        count += d2[t] < radius2
    return count


def scan_workspace(n):
    """Scratch of :func:`load_cell` / :func:`scan`: ``(nb, nid, npos, d2)``."""
    return np.empty((3, n)), np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n)


scan_workspace_jit = njit(cache=True, nogil=True)(scan_workspace)


@njit(**LEAF)
def visit(a, first, p, grid, lo, hi, nb, nid, npos, m):
    """Body at search position ``a`` (visited for ``a = first, first + 1, ...``) and the count
    of loaded candidates: on the grid, the windows are searched for the cell of ``first``, sweep
    to each later cell and the cell is loaded when ``a`` starts one; all pairs load every body
    once. Then :func:`scan` with ``me = a``. Runs from different ``first`` (threads over one
    env's bodies) load each cell's candidates in the same order."""
    order, keys, _, dims, ps = grid
    if order.shape[0] > 0:
        if a == first:
            search_windows(keys, dims, a, lo, hi)
            m = load_cell(ps, order, lo, hi, nb, nid, npos)
        elif keys[a] != keys[a - 1]:
            sweep_windows(keys, dims, a, lo, hi)
            m = load_cell(ps, order, lo, hi, nb, nid, npos)
        return order[a], m
    return visit_all_pairs(a, first, p, grid, lo, hi, nb, nid, npos, m)


@njit(cache=True, nogil=True)
def all_pairs_structure(p, radius, force_grid):
    """The all-pairs marker, of :func:`search_structure`'s type: what it returns below
    ``GRID_MIN_BODIES`` without ``force_grid``. A kernel for few bodies calls this and
    :func:`visit_all_pairs` instead, and so never compiles the grid."""
    e = np.empty(0, np.int64)
    return (e, e, e, np.empty(3, np.int64), np.empty((0, 3)))


@njit(**LEAF, inline="always")
def visit_all_pairs(a, first, p, grid, lo, hi, nb, nid, npos, m):
    """:func:`visit` on the all-pairs marker."""
    if a == first:
        m = load_all(p, nb, nid, npos)
    return a, m


@njit(cache=True, nogil=True)
def search_structure(p, radius, force_grid):
    """The grid for ``p`` when it pays (or ``force_grid``), else the all-pairs marker."""
    n = p.shape[0]
    if force_grid or n >= GRID_MIN_BODIES:
        return build_grid(p, radius)
    return all_pairs_structure(p, radius, force_grid)


@njit(cache=True, nogil=True)
def candidates(p, i, radius2, grid, buf_j, buf_d2):
    """Write the bodies within ``sqrt(radius2)`` of body ``i`` into ``buf_j``/``buf_d2``; return
    their count. ``grid`` is :func:`search_structure`'s result. One-off query (binary search)."""
    order, keys, rank, dims, ps = grid
    nb, nid, npos, d2 = scan_workspace_jit(p.shape[0])
    if order.shape[0] == 0:
        m = load_all(p, nb, nid, npos)
        return scan(nb, nid, npos, m, p[i, 0], p[i, 1], p[i, 2], i, radius2, d2, buf_j, buf_d2)
    lo = np.empty(9, np.int64)
    hi = np.empty(9, np.int64)
    search_windows(keys, dims, rank[i], lo, hi)
    m = load_cell(ps, order, lo, hi, nb, nid, npos)
    return scan(nb, nid, npos, m, p[i, 0], p[i, 1], p[i, 2], rank[i], radius2, d2, buf_j, buf_d2)


@njit(cache=True, nogil=True)
def _sweep_scratch(n):
    """A body's candidate buffers, the 9 windows (at 0) and :func:`scan_workspace`."""
    nb, nid, npos, d2 = scan_workspace_jit(n)
    return (np.empty(n, np.int64), np.empty(n), np.zeros(9, np.int64), np.zeros(9, np.int64),
            nb, nid, npos, d2)


@njit(cache=True, nogil=True)
def _all_lists(p, radius, force_grid, sweep):
    n = p.shape[0]
    grid = search_structure(p, radius, force_grid)
    order, keys, _, dims, ps = grid
    r2 = radius * radius
    buf_j, buf_d2, lo, hi, nb, nid, npos, d2 = _sweep_scratch(n)
    counts = np.zeros(n, np.int64)
    out_j = np.zeros((n, n), np.int64)
    out_d2 = np.zeros((n, n))
    m = np.int64(0)  # not 0: a literal passed on compiles the callee again, as Literal[int](0)
    for a in range(n):
        if sweep and order.shape[0] > 0:  # as the step visits them
            i, m = visit(a, 0, p, grid, lo, hi, nb, nid, npos, m)
            c = scan(nb, nid, npos, m, p[i, 0], p[i, 1], p[i, 2], a, r2, d2, buf_j, buf_d2)
        else:
            i = a
            c = candidates(p, i, r2, grid, buf_j, buf_d2)
        counts[i] = c
        out_j[i, :c] = buf_j[:c]
        out_d2[i, :c] = buf_d2[:c]
    return counts, out_j, out_d2, order.shape[0] > 0


def neighbour_lists(p: np.ndarray, radius: float, force_grid: bool = False, sweep: bool = True):
    """For tests and analysis: per body, ``(indices, squared distances)`` in search order, and
    whether the grid ran. ``sweep`` visits bodies in sorted order with :func:`sweep_windows` (as
    the step does); else one :func:`candidates` query per body."""
    p = np.ascontiguousarray(p, dtype=float)
    counts, out_j, out_d2, used = _all_lists(p, float(radius), bool(force_grid), bool(sweep))
    lists = [(out_j[i, :c].copy(), out_d2[i, :c].copy()) for i, c in enumerate(counts)]
    return lists, bool(used)


def neighbours_within(p: np.ndarray, radius: float, force_grid: bool = False):
    """For tests and analysis: list of sorted neighbour index arrays per body within ``radius``."""
    lists, _ = neighbour_lists(p, radius, force_grid)
    return [np.sort(j) for j, _ in lists]


@njit(cache=True, nogil=True)
def closest_pair(p, radius):
    """``(i, j, d2)``: the pair ``i < j`` with the smallest squared distance ``d2`` below
    ``radius^2`` (ties: smallest ``i``, then ``j``), or ``(-1, -1, inf)``; grid or all pairs as
    the step's search, O(n) for a crowd instead of an n x n distance matrix."""
    n = p.shape[0]
    grid = search_structure(p, radius, False)
    r2 = radius * radius
    buf_j, buf_d2, lo, hi, nb, nid, npos, d2 = _sweep_scratch(n)
    bi, bj, bd = -1, -1, np.inf
    m = np.int64(0)  # (as in _all_lists)
    for a in range(n):
        i, m = visit(a, 0, p, grid, lo, hi, nb, nid, npos, m)
        c = scan(nb, nid, npos, m, p[i, 0], p[i, 1], p[i, 2], a, r2, d2, buf_j, buf_d2)
        for q in range(c):
            j = buf_j[q]
            if j > i and (buf_d2[q] < bd or (buf_d2[q] == bd and (i < bi or (i == bi and j < bj)))):
                bi, bj, bd = i, j, buf_d2[q]
    return bi, bj, bd
