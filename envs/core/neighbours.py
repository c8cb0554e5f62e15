"""Fixed-radius neighbour search for one env's bodies: all pairs for few bodies, a cell grid beyond.

Both paths return the same candidates (every ``j != i`` with ``|p_j - p_i|^2 < radius^2``), only in
a different order; consumers that rank them break ties by index, so results do not depend on which
path ran.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

# Below this many bodies checking all pairs beats building a grid (measured with
# benchmarks/step_speed.py: break-even near 40-60 bodies on these machines).
GRID_MIN_BODIES = 48
# Cells per axis beyond which linear cell keys could overflow int64: fall back to all pairs.
_MAX_CELLS_AXIS = 1 << 20


@njit(cache=True)
def build_grid(p, radius):
    """Sort bodies by cell (cell edge ``radius``): returns ``(order, keys_sorted, cell, dims)``,
    or empty arrays when the bodies are spread too far for 63-bit keys."""
    n = p.shape[0]
    cell = np.empty((n, 3), dtype=np.int64)
    lo = np.empty(3, dtype=np.int64)
    hi = np.empty(3, dtype=np.int64)
    for k in range(3):
        lo[k] = 1 << 62
        hi[k] = -(1 << 62)
    for i in range(n):
        for k in range(3):
            c = int(math.floor(p[i, k] / radius))
            cell[i, k] = c
            if c < lo[k]:
                lo[k] = c
            if c > hi[k]:
                hi[k] = c
    dims = np.empty(3, dtype=np.int64)
    for k in range(3):
        dims[k] = hi[k] - lo[k] + 1
        if dims[k] > _MAX_CELLS_AXIS:
            return (np.empty(0, np.int64), np.empty(0, np.int64), cell, dims)
    keys = np.empty(n, dtype=np.int64)
    for i in range(n):
        for k in range(3):
            cell[i, k] -= lo[k]
        keys[i] = (cell[i, 0] * dims[1] + cell[i, 1]) * dims[2] + cell[i, 2]
    order = np.argsort(keys, kind="mergesort")
    return order, keys[order], cell, dims


@njit(cache=True)
def candidates(p, i, radius2, grid, buf_j, buf_d2):
    """Write the bodies within ``sqrt(radius2)`` of body ``i`` into ``buf_j``/``buf_d2``; return
    their count. ``grid`` is :func:`build_grid`'s result, or an empty-order tuple for all pairs."""
    order, keys, cell, dims = grid
    n = p.shape[0]
    count = 0
    if order.shape[0] == 0:
        for j in range(n):
            if j == i:
                continue
            dx = p[j, 0] - p[i, 0]
            dy = p[j, 1] - p[i, 1]
            dz = p[j, 2] - p[i, 2]
            d2 = dx * dx + dy * dy + dz * dz
            if d2 < radius2:
                buf_j[count] = j
                buf_d2[count] = d2
                count += 1
        return count
    for ox in range(-1, 2):
        cx = cell[i, 0] + ox
        if cx < 0 or cx >= dims[0]:
            continue
        for oy in range(-1, 2):
            cy = cell[i, 1] + oy
            if cy < 0 or cy >= dims[1]:
                continue
            for oz in range(-1, 2):
                cz = cell[i, 2] + oz
                if cz < 0 or cz >= dims[2]:
                    continue
                key = (cx * dims[1] + cy) * dims[2] + cz
                a = np.searchsorted(keys, key)
                while a < keys.shape[0] and keys[a] == key:
                    j = order[a]
                    a += 1
                    if j == i:
                        continue
                    dx = p[j, 0] - p[i, 0]
                    dy = p[j, 1] - p[i, 1]
                    dz = p[j, 2] - p[i, 2]
                    d2 = dx * dx + dy * dy + dz * dz
                    if d2 < radius2:
                        buf_j[count] = j
                        buf_d2[count] = d2
                        count += 1
    return count


@njit(cache=True)
def search_structure(p, radius, force_grid):
    """The grid for ``p`` when it pays (or ``force_grid``), else the all-pairs marker."""
    n = p.shape[0]
    if force_grid or n >= GRID_MIN_BODIES:
        return build_grid(p, radius)
    return (np.empty(0, np.int64), np.empty(0, np.int64), np.empty((n, 3), np.int64),
            np.empty(3, np.int64))


def neighbours_within(p: np.ndarray, radius: float, force_grid: bool = False):
    """For tests and analysis: list of sorted neighbour index arrays per body within ``radius``."""
    p = np.ascontiguousarray(p, dtype=float)
    grid = search_structure(p, float(radius), bool(force_grid))
    n = p.shape[0]
    buf_j = np.empty(n, np.int64)
    buf_d2 = np.empty(n)
    out = []
    for i in range(n):
        c = candidates(p, i, radius * radius, grid, buf_j, buf_d2)
        out.append(np.sort(buf_j[:c]))
    return out
