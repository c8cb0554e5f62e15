"""SO(3) and SE(3) maps on batches (SPEC 1, 2).

Each formula is written once as a small numba kernel on one 3-vector or 3x3 matrix (``*_1``),
used by the fused step, and wrapped for arrays of any leading shape by the numpy-facing
functions below. ``NUMBA_DISABLE_JIT=1`` runs the kernels as plain Python.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from . import LEAF

# Below this angle the Rodrigues / Jacobian coefficients are evaluated by their Taylor series:
# the closed forms lose all digits to cancellation there.
_SMALL = 1e-4


@njit(**LEAF, inline="always")
def exp_coefficients(t):
    """(sin t / t, (1 - cos t) / t^2, (t - sin t) / t^3), series near t = 0 (SPEC 1, 2)."""
    if t < _SMALL:
        t2 = t * t
        return 1.0 - t2 / 6.0, 0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0
    s = math.sin(t)
    h = math.sin(0.5 * t) / (0.5 * t)
    # (1 - cos t)/t^2 in half-angle form: the direct form cancels to ~eps/t^2 absolute error,
    # which J(u) (where it multiplies hat(u), not hat(u)^2) would show as ~1e-13 just above _SMALL.
    return s / t, 0.5 * h * h, (t - s) / (t * t * t)


@njit(**LEAF)
def se3_step_1(R, p, v, w, dt, R_out, p_out):
    """One exact zero-order-hold step of a body twist (SPEC 2).

    ``R_out = R exp(hat(w dt))``, ``p_out = p + R J(w dt) v dt``; ``R_out``/``p_out`` may be
    ``R``/``p`` (every entry is read before any is written).
    """
    (p_out[0], p_out[1], p_out[2], R_out[0, 0], R_out[0, 1], R_out[0, 2], R_out[1, 0],
     R_out[1, 1], R_out[1, 2], R_out[2, 0], R_out[2, 1], R_out[2, 2]) = se3_step_scalars(
        R[0, 0], R[0, 1], R[0, 2], R[1, 0], R[1, 1], R[1, 2], R[2, 0], R[2, 1], R[2, 2],
        p[0], p[1], p[2], v[0], v[1], v[2], w[0], w[1], w[2], dt)


@njit(**LEAF, inline="always")
def se3_step_scalars(R00, R01, R02, R10, R11, R12, R20, R21, R22, p0, p1, p2, v0, v1, v2,
                     w0, w1, w2, dt):
    """:func:`se3_step_1` on scalars (SPEC 2): ``(p_out, R_out)`` as 12 floats, ``R_out``
    row-major. The step kernel calls this with its arrays' entries: passing a body's rows as array
    views would cost reference counts per body."""
    ux = w0 * dt
    uy = w1 * dt
    uz = w2 * dt
    t = math.sqrt(ux * ux + uy * uy + uz * uz)
    a, b, c = exp_coefficients(t)
    # hat(u), exp(hat(u)) = E and J(u) as scalars h_rs, E_rs, J_rs, term for term the loops
    # I + a hat + b hat^2 and I + b hat + c hat^2 written out: no array is allocated per body.
    h00 = 0.0
    h01 = -uz
    h02 = uy
    h10 = uz
    h11 = 0.0
    h12 = -ux
    h20 = -uy
    h21 = ux
    h22 = 0.0
    q = h00 * h00 + h01 * h10 + h02 * h20
    E00 = 1.0 + a * h00 + b * q
    J00 = 1.0 + b * h00 + c * q
    q = h00 * h01 + h01 * h11 + h02 * h21
    E01 = 0.0 + a * h01 + b * q
    J01 = 0.0 + b * h01 + c * q
    q = h00 * h02 + h01 * h12 + h02 * h22
    E02 = 0.0 + a * h02 + b * q
    J02 = 0.0 + b * h02 + c * q
    q = h10 * h00 + h11 * h10 + h12 * h20
    E10 = 0.0 + a * h10 + b * q
    J10 = 0.0 + b * h10 + c * q
    q = h10 * h01 + h11 * h11 + h12 * h21
    E11 = 1.0 + a * h11 + b * q
    J11 = 1.0 + b * h11 + c * q
    q = h10 * h02 + h11 * h12 + h12 * h22
    E12 = 0.0 + a * h12 + b * q
    J12 = 0.0 + b * h12 + c * q
    q = h20 * h00 + h21 * h10 + h22 * h20
    E20 = 0.0 + a * h20 + b * q
    J20 = 0.0 + b * h20 + c * q
    q = h20 * h01 + h21 * h11 + h22 * h21
    E21 = 0.0 + a * h21 + b * q
    J21 = 0.0 + b * h21 + c * q
    q = h20 * h02 + h21 * h12 + h22 * h22
    E22 = 1.0 + a * h22 + b * q
    J22 = 1.0 + b * h22 + c * q
    d0 = (J00 * v0 + J01 * v1 + J02 * v2) * dt
    d1 = (J10 * v0 + J11 * v1 + J12 * v2) * dt
    d2 = (J20 * v0 + J21 * v1 + J22 * v2) * dt
    return (p0 + R00 * d0 + R01 * d1 + R02 * d2,
            p1 + R10 * d0 + R11 * d1 + R12 * d2,
            p2 + R20 * d0 + R21 * d1 + R22 * d2,
            R00 * E00 + R01 * E10 + R02 * E20,
            R00 * E01 + R01 * E11 + R02 * E21,
            R00 * E02 + R01 * E12 + R02 * E22,
            R10 * E00 + R11 * E10 + R12 * E20,
            R10 * E01 + R11 * E11 + R12 * E21,
            R10 * E02 + R11 * E12 + R12 * E22,
            R20 * E00 + R21 * E10 + R22 * E20,
            R20 * E01 + R21 * E11 + R22 * E21,
            R20 * E02 + R21 * E12 + R22 * E22)


@njit(cache=True, nogil=True)
def _se3_step_batch(R, p, v, w, dt):
    n = R.shape[0]
    R_out = np.empty_like(R)
    p_out = np.empty_like(p)
    for i in range(n):
        se3_step_1(R[i], p[i], v[i], w[i], dt, R_out[i], p_out[i])
    return R_out, p_out


# ---------------------------------------------------------------- numpy-facing batched maps


def hat(w: np.ndarray) -> np.ndarray:
    """Skew matrices of ``w`` (..., 3): ``hat(w) @ x == cross(w, x)`` (SPEC 1)."""
    w = np.asarray(w, dtype=float)
    out = np.zeros(w.shape[:-1] + (3, 3))
    out[..., 0, 1] = -w[..., 2]
    out[..., 0, 2] = w[..., 1]
    out[..., 1, 0] = w[..., 2]
    out[..., 1, 2] = -w[..., 0]
    out[..., 2, 0] = -w[..., 1]
    out[..., 2, 1] = w[..., 0]
    return out


def vee(S: np.ndarray) -> np.ndarray:
    """Inverse of :func:`hat` on skew matrices (..., 3, 3) (SPEC 1)."""
    S = np.asarray(S, dtype=float)
    return np.stack([S[..., 2, 1], S[..., 0, 2], S[..., 1, 0]], axis=-1)


def sk(M: np.ndarray) -> np.ndarray:
    """``sk(M) = vee((M - M^T)/2)`` (SPEC 1); ``sin(theta) xi`` for a rotation about ``xi``."""
    M = np.asarray(M, dtype=float)
    return 0.5 * np.stack(
        [M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0], M[..., 1, 0] - M[..., 0, 1]],
        axis=-1,
    )


def phi(R: np.ndarray) -> np.ndarray:
    """Attitude energy ``phi(R) = 1/2 tr(I - R) = 1 - cos(theta)`` (SPEC 1)."""
    R = np.asarray(R, dtype=float)
    return 0.5 * (3.0 - np.trace(R, axis1=-2, axis2=-1))


def _coefficients(t: np.ndarray):
    small = t < _SMALL
    ts = np.where(small, 1.0, t)
    t2 = t * t
    a = np.where(small, 1.0 - t2 / 6.0, np.sin(ts) / ts)
    half = np.sin(0.5 * ts) / (0.5 * ts)
    b = np.where(small, 0.5 - t2 / 24.0, 0.5 * half * half)  # half-angle form, see above
    c = np.where(small, 1.0 / 6.0 - t2 / 120.0, (ts - np.sin(ts)) / ts**3)
    return a, b, c


def exp_so3(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula ``exp(hat(w))`` for ``w`` (..., 3), series near 0 (SPEC 1)."""
    w = np.asarray(w, dtype=float)
    t = np.linalg.norm(w, axis=-1)
    a, b, _ = _coefficients(t)
    H = hat(w)
    return np.eye(3) + a[..., None, None] * H + b[..., None, None] * (H @ H)


def left_jacobian(u: np.ndarray) -> np.ndarray:
    """``J(u) = I + (1 - cos t)/t^2 hat(u) + (t - sin t)/t^3 hat(u)^2`` (SPEC 2)."""
    u = np.asarray(u, dtype=float)
    t = np.linalg.norm(u, axis=-1)
    _, b, c = _coefficients(t)
    H = hat(u)
    return np.eye(3) + b[..., None, None] * H + c[..., None, None] * (H @ H)


def log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vector of ``R`` (..., 3, 3) with angle in [0, pi] (inverse of :func:`exp_so3`)."""
    from scipy.spatial.transform import Rotation

    R = np.asarray(R, dtype=float)
    flat = R.reshape(-1, 3, 3)
    return Rotation.from_matrix(flat).as_rotvec().reshape(R.shape[:-2] + (3,))


def rotation_angle(M: np.ndarray) -> np.ndarray:
    """Angle in [0, pi] of rotations ``M`` (..., 3, 3), robust at both ends (SPEC 7)."""
    M = np.asarray(M, dtype=float)
    s = np.linalg.norm(sk(M), axis=-1)
    c = 0.5 * (np.trace(M, axis1=-2, axis2=-1) - 1.0)
    return np.arctan2(s, c)


def se3_step(R, p, v, w, dt):
    """Exact SE(3) step of body twists for arrays (..., 3, 3), (..., 3) (SPEC 2).

    Returns ``(R exp(hat(w dt)), p + R J(w dt) v dt)`` as new arrays.
    """
    R = np.ascontiguousarray(R, dtype=float)
    p = np.ascontiguousarray(p, dtype=float)
    lead = p.shape[:-1]
    R_out, p_out = _se3_step_batch(
        R.reshape(-1, 3, 3),
        p.reshape(-1, 3),
        np.ascontiguousarray(np.broadcast_to(v, p.shape), dtype=float).reshape(-1, 3),
        np.ascontiguousarray(np.broadcast_to(w, p.shape), dtype=float).reshape(-1, 3),
        float(dt),
    )
    return R_out.reshape(lead + (3, 3)), p_out.reshape(lead + (3,))


def random_rotations(rng: np.random.Generator, size: int, max_angle: float = np.pi,
                     planar: bool = False) -> np.ndarray:
    """``size`` rotations with angle uniform in [0, max_angle] about a uniform axis (the start
    attitudes; with ``max_angle < pi / 2`` they satisfy SA1, SPEC 1).

    ``planar`` rotates about ``z`` only, angle uniform in [-max_angle, max_angle].
    """
    if planar:
        axis = np.tile([0.0, 0.0, 1.0], (size, 1))
        angle = rng.uniform(-max_angle, max_angle, size)
    else:
        axis = rng.normal(size=(size, 3))
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        angle = rng.uniform(0.0, max_angle, size)
    return exp_so3(axis * angle[:, None])


def rotation_defect(R: np.ndarray) -> np.ndarray:
    """``max |R^T R - I|`` and ``|det R - 1|`` combined, per matrix: 0 for a rotation."""
    R = np.asarray(R, dtype=float)
    # a non-finite matrix has a NaN defect, a huge one an inf: no warning either way
    with np.errstate(over="ignore", invalid="ignore"):
        orth = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(axis=(-2, -1))
        det = np.linalg.det(R)
    return np.maximum(orth, np.abs(det - 1.0))


#: defect (:func:`rotation_defect`) above which :func:`nearest_rotations` projects a matrix;
#: rotations computed in float64 stay far below it, and keep their bits
PROJECT_DEFECT = 1e-12


def nearest_rotations(R: np.ndarray, tol: float) -> np.ndarray:
    """``R`` (..., 3, 3) with each matrix whose defect lies in ``(PROJECT_DEFECT, tol]`` replaced
    by the nearest rotation, the polar factor ``U V^T`` of its SVD (SPEC 2 keeps ``R_i`` in
    SO(3)); others unchanged (a caller refuses those beyond ``tol``). A start accepted within
    ``tol`` then steps exactly in SO(3), and no attitude entry leaves [-1, 1]."""
    R = np.array(R, dtype=float)
    defect = rotation_defect(R)
    near = (defect > PROJECT_DEFECT) & (defect <= tol)
    if near.any():
        U, _, Vt = np.linalg.svd(R[near])
        R[near] = U @ Vt
    return R
