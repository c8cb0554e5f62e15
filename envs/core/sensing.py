"""What each body senses, and its share of the potential, for one env (SPEC 4, 6; layout.py).

One pass over a body's graph neighbours, nearby bodies and obstacles writes its observation row
(float32, in the layout of :mod:`envs.core.layout`), its share ``V_i`` with each ``U`` capped at
``u_cap``, its clearance (capped at ``sensing_radius - r``), and whether it collides.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .neighbours import candidates, search_structure
from .potentials import avoidance_1

# Field widths of layout.py's blocks, repeated here because numba kernels cannot read dataclasses.
NBR_W = 14
NEAR_W = 4
OBS_W = 4


@njit(cache=True)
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


@njit(cache=True)
def sense_env(p, R, offsets, indptr, nbr, wts, centres, radii, v_c, w_c,
              r, R_avoid, S, c_att, u_cap, collisions, k_near, k_obs, max_deg,
              obs, V, clear, hit, force_grid):
    """Fill ``obs`` (n, D), ``V`` (n,), ``clear`` (n,), ``hit`` (n,) for one env's poses."""
    n = p.shape[0]
    K = centres.shape[0]
    r2 = r * r
    R2 = R_avoid * R_avoid
    S2 = S * S
    off_nbr = 6
    off_near = off_nbr + NBR_W * max_deg
    off_obs = off_near + NEAR_W * k_near
    grid = search_structure(p, S, force_grid)
    buf_j = np.empty(n, np.int64)
    buf_d2 = np.empty(n)
    top_d = np.empty(max(k_near, 1))
    top_j = np.empty(max(k_near, 1), np.int64)
    otop_d = np.empty(max(k_obs, 1))
    otop_j = np.empty(max(k_obs, 1), np.int64)
    for i in range(n):
        Ri = R[i]
        row = obs[i]
        row[:] = 0.0
        # reference motion in the body frame
        for a in range(3):
            row[a] = Ri[0, a] * v_c[0] + Ri[1, a] * v_c[1] + Ri[2, a] * v_c[2]
            row[3 + a] = w_c[a]
        Vi = 0.0
        zi0 = p[i, 0] + offsets[i, 0]
        zi1 = p[i, 1] + offsets[i, 1]
        zi2 = p[i, 2] + offsets[i, 2]
        # graph neighbours: offset disagreement and relative attitude (SPEC 6)
        for s in range(indptr[i + 1] - indptr[i]):
            e = indptr[i] + s
            j = nbr[e]
            w = wts[e]
            d0 = p[j, 0] + offsets[j, 0] - zi0
            d1 = p[j, 1] + offsets[j, 1] - zi1
            d2 = p[j, 2] + offsets[j, 2] - zi2
            base = off_nbr + NBR_W * s
            tr = 0.0
            for a in range(3):
                row[base + a] = Ri[0, a] * d0 + Ri[1, a] * d1 + Ri[2, a] * d2
                for b in range(3):
                    m = Ri[0, a] * R[j, 0, b] + Ri[1, a] * R[j, 1, b] + Ri[2, a] * R[j, 2, b]
                    row[base + 3 + 3 * a + b] = m
                    if a == b:
                        tr += m
            row[base + 12] = w
            row[base + 13] = 1.0
            Vi += 0.5 * w * (d0 * d0 + d1 * d1 + d2 * d2) + 0.5 * c_att * w * 0.5 * (3.0 - tr)
        # nearby bodies: avoidance (SPEC 4, 6), clearance, nearest-first slots
        ci = S - r
        hi = False
        c = candidates(p, i, S2, grid, buf_j, buf_d2)
        cnt = 0
        for q in range(c):
            d2q = buf_d2[q]
            if collisions:
                Vi += 0.25 * min(avoidance_1(d2q, r2, R2), u_cap)
                if d2q <= r2:
                    hi = True
            dq = math.sqrt(d2q) - r
            if dq < ci:
                ci = dq
            if k_near > 0:
                cnt = _insert(top_d, top_j, cnt, k_near, d2q, buf_j[q])
        for s in range(cnt):
            j = top_j[s]
            d0 = p[j, 0] - p[i, 0]
            d1 = p[j, 1] - p[i, 1]
            d2 = p[j, 2] - p[i, 2]
            base = off_near + NEAR_W * s
            for a in range(3):
                row[base + a] = Ri[0, a] * d0 + Ri[1, a] * d1 + Ri[2, a] * d2
            row[base + 3] = 1.0
        # obstacles: closest surface point pt_ik (SPEC 4)
        cnt = 0
        for k in range(K):
            e0 = p[i, 0] - centres[k, 0]
            e1 = p[i, 1] - centres[k, 1]
            e2 = p[i, 2] - centres[k, 2]
            dist = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
            ds = dist - radii[k]  # signed distance to the surface
            if ds <= r:
                hi = True
                Vi += 0.5 * u_cap
            else:
                Vi += 0.5 * min(avoidance_1(ds * ds, r2, R2), u_cap)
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
                row[base + a] = f * (Ri[0, a] * e0 + Ri[1, a] * e1 + Ri[2, a] * e2)
            row[base + 3] = 1.0
        V[i] = Vi
        clear[i] = ci
        hit[i] = hi
