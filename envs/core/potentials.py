"""Avoidance functions, obstacle closest points and the potential ``V_c`` (SPEC 4, 6).

The scalar kernels (``*_1``) are the single home of each formula; the fused step calls them, and
the array functions below call them too (vectorized), so the reward, the metrics and the
``avoidance`` baseline use the same code. The dense array versions cost O(n^2) and exist for
policies, tests and analysis, not for the step.
"""
from __future__ import annotations

import math

import numpy as np
from numba import config, njit, vectorize

from . import LEAF
from .so3 import phi


@njit(cache=True, nogil=True, inline="always")
def avoidance_1(d2, r2, R2):
    """``U(d) = min(0, (d^2 - R^2)/(d^2 - r^2))^2`` if ``d > r``, else ``inf`` (SPEC 4)."""
    if d2 >= R2:
        return 0.0
    if d2 <= r2:
        return math.inf
    q = (d2 - R2) / (d2 - r2)
    return q * q


@njit(**LEAF)
def avoidance_coef_1(d2, r2, R2):
    """``c`` with ``g(x) = grad U(x) / 4 = c x``: ``(R^2 - r^2)(d^2 - R^2)/(d^2 - r^2)^3`` on
    ``r < d < R``, else 0 (SPEC 4)."""
    if d2 >= R2 or d2 <= r2:
        return 0.0
    e = d2 - r2
    return (R2 - r2) * (d2 - R2) / (e * e * e)


if config.DISABLE_JIT:  # numba's vectorize compiles even then, and cannot call plain functions
    _avoidance_vec = np.vectorize(avoidance_1, otypes=[float])
    _avoidance_coef_vec = np.vectorize(avoidance_coef_1, otypes=[float])
else:
    @vectorize(["float64(float64, float64, float64)"], cache=True)
    def _avoidance_vec(d2, r2, R2):
        return avoidance_1(d2, r2, R2)

    @vectorize(["float64(float64, float64, float64)"], cache=True)
    def _avoidance_coef_vec(d2, r2, R2):
        return avoidance_coef_1(d2, r2, R2)


def avoidance(d, r: float, R: float) -> np.ndarray:
    """``U(d)`` for distances ``d`` (any shape); ``inf`` at and below ``r`` (SPEC 4)."""
    d = np.asarray(d, dtype=float)
    return _avoidance_vec(d * d, r * r, R * R)


def avoidance_g(x, r: float, R: float) -> np.ndarray:
    """``g(x) = grad U(x) / 4`` for relative positions ``x`` (..., 3) (SPEC 4)."""
    x = np.asarray(x, dtype=float)
    d2 = np.einsum("...k,...k->...", x, x)
    return _avoidance_coef_vec(d2, r * r, R * R)[..., None] * x


def closest_obstacle_points(p, centres, radii) -> np.ndarray:
    """``pt_ik = mu p_i + (1 - mu) o_k``, ``mu = rho_k / |p_i - o_k|`` (SPEC 4).

    ``p`` (..., n, 3), ``centres`` (K, 3), ``radii`` (K,) -> (..., n, K, 3).
    """
    p = np.asarray(p, dtype=float)[..., :, None, :]
    o = np.asarray(centres, dtype=float)
    dist = np.linalg.norm(p - o, axis=-1, keepdims=True)
    mu = np.asarray(radii, dtype=float)[:, None] / np.maximum(dist, 1e-300)
    return mu * p + (1.0 - mu) * o


def potential_shares(p, R, offsets, weights, *, r: float, R_avoid: float, centres=None,
                     radii=None, c_att: float = 1.0, collisions: bool = True,
                     u_cap: float = math.inf) -> np.ndarray:
    """Per-body shares ``V_i`` (SPEC 6), dense, for ``p`` (..., n, 3) and ``R`` (..., n, 3, 3).

    ``V_i = 1/2 sum_j w_ij |z_i - z_j|^2 + c_att/2 sum_j w_ij phi(R_i^T R_j)
    + 1/4 sum_{j != i} U(|p_i - p_j|) + 1/2 sum_k U(|p_i - pt_ik|)``, each ``U`` capped at
    ``u_cap`` (the body-body term only when ``collisions``).
    """
    p = np.asarray(p, dtype=float)
    R = np.asarray(R, dtype=float)
    W = np.asarray(weights, dtype=float)
    z = p + np.asarray(offsets, dtype=float)
    dz = z[..., :, None, :] - z[..., None, :, :]
    V = 0.5 * np.einsum("ij,...ij->...i", W, np.einsum("...k,...k->...", dz, dz))
    rel = np.einsum("...ikl,...jkm->...ijlm", R, R)  # R_i^T R_j
    V = V + 0.5 * c_att * np.einsum("ij,...ij->...i", W, phi(rel))
    if collisions:
        d = np.linalg.norm(p[..., :, None, :] - p[..., None, :, :], axis=-1)
        n = p.shape[-2]
        U = np.minimum(avoidance(d, r, R_avoid), u_cap)
        U[..., np.arange(n), np.arange(n)] = 0.0
        V = V + 0.25 * U.sum(axis=-1)
    if centres is not None and len(centres):
        # signed surface distance |p_i - o_k| - rho_k: a body inside an obstacle is in collision
        ds = obstacle_distances(p, centres, radii)
        U = np.where(ds <= r, np.inf, avoidance(np.maximum(ds, r), r, R_avoid))
        V = V + 0.5 * np.minimum(U, u_cap).sum(axis=-1)
    return V


def obstacle_distances(p, centres, radii) -> np.ndarray:
    """Signed distances ``|p_i - o_k| - rho_k`` (..., n, K); body ``i`` collides with obstacle
    ``k`` iff this is ``<= r`` (SPEC 4)."""
    p = np.asarray(p, dtype=float)[..., :, None, :]
    return np.linalg.norm(p - np.asarray(centres, dtype=float), axis=-1) - np.asarray(radii, float)


@njit(cache=True, nogil=True, inline="always")
def _surface_gap(p, i, centres, radii, k):
    """``|p_i - o_k| - rho_k`` (SPEC 4), summed as :func:`obstacle_distances`' norm sums."""
    dx = p[i, 0] - centres[k, 0]
    dy = p[i, 1] - centres[k, 1]
    dz = p[i, 2] - centres[k, 2]
    return math.sqrt(dx * dx + dy * dy + dz * dz) - radii[k]


@njit(cache=True, nogil=True)
def nearest_obstacle_gap(p, centres, radii):
    """``(g, i, k)``: the smallest :func:`obstacle_distances` entry of ``p`` (n, 3) and its first
    ``(i, k)`` in row-major order (``np.argmin``'s), bit for bit, without the (n, K) array (its
    numpy form took 12.5 GB and ~5 s at 100,000 bodies and 2,000 obstacles). ``inf`` for none."""
    best = math.inf
    bi = 0
    bk = 0
    for i in range(p.shape[0]):
        for k in range(centres.shape[0]):
            g = _surface_gap(p, i, centres, radii, k)
            if g < best:
                best = g
                bi = i
                bk = k
    return best, bi, bk


@njit(cache=True, nogil=True)
def clear_of_obstacles(p, centres, radii, r, a):
    """Rows of ``p`` (n, 3) whose :func:`obstacle_distances` minus ``r``, then minus ``a``, is
    above 0 for every obstacle (the lattice's free sites), as numpy computes it, bit for bit."""
    keep = np.ones(p.shape[0], dtype=np.bool_)
    for i in range(p.shape[0]):
        for k in range(centres.shape[0]):
            if not (_surface_gap(p, i, centres, radii, k) - r - a > 0):
                keep[i] = False
                break
    return keep


#: body-obstacle distances :func:`obstacle_distance_blocks` computes at a time (~100 MB)
DISTANCE_BLOCK = 1 << 22


def obstacle_distance_blocks(p, centres, radii, block: int | None = None):
    """:func:`obstacle_distances` of ``p`` (n, 3) in row blocks ``(start, (rows, K))``, at most
    ``block`` distances each (default :data:`DISTANCE_BLOCK`): n x K x 3 at once was 5.3 GB at
    100,000 bodies and 2,000 obstacles."""
    p = np.asarray(p, dtype=float)
    rows = max(1, (DISTANCE_BLOCK if block is None else block) // max(1, len(radii)))
    for i in range(0, p.shape[0], rows):
        yield i, obstacle_distances(p[i:i + rows], centres, radii)


def position_gradient(p, offsets, weights, *, r: float, R_avoid: float, centres=None, radii=None,
                      collisions: bool = True) -> np.ndarray:
    """``grad_{p_i} V_c = 2 [sum_j w_ij (z_i - z_j) + sum_j g(p_i - p_j) + sum_k g(p_i - pt_ik)]``
    for symmetric weights, valid where no pair is at or inside ``r`` (SPEC 5.4, 6)."""
    p = np.asarray(p, dtype=float)
    W = np.asarray(weights, dtype=float)
    z = p + np.asarray(offsets, dtype=float)
    grad = np.einsum("ij,...ijk->...ik", W, z[..., :, None, :] - z[..., None, :, :])
    if collisions:
        grad = grad + avoidance_g(p[..., :, None, :] - p[..., None, :, :], r, R_avoid).sum(-2)
    if centres is not None and len(centres):
        pt = closest_obstacle_points(p, centres, radii)
        grad = grad + avoidance_g(p[..., :, None, :] - pt, r, R_avoid).sum(-2)
    return 2.0 * grad
