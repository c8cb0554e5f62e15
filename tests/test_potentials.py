"""Avoidance function, obstacle points and V_c of envs.core.potentials (SPEC 4, 5.4, 6).

References here are written from the SPEC with plain loops, independent of the module.
Finite differences are central with step h; their error is ~h^2 |f'''|/6 + eps |f|/h, bounded
per test below.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from envs.core.potentials import (
    avoidance, avoidance_g, closest_obstacle_points, obstacle_distances, position_gradient,
    potential_shares,
)
from envs.core.so3 import random_rotations

SEEDS = [0, 1, 2, 3]
RADII = [(0.2, 0.6), (1.0, 1.5), (0.05, 3.0)]


def U_ref(d, r, R):
    """SPEC 4: U(d) = min(0, (d^2 - R^2)/(d^2 - r^2))^2 for d > r, inf at and below r."""
    if d <= r:
        return math.inf
    return min(0.0, (d * d - R * R) / (d * d - r * r)) ** 2


def g_ref(x, r, R):
    """SPEC 4: g(x) = grad U / 4 = (R^2 - r^2)(d^2 - R^2)/(d^2 - r^2)^3 x on r < d < R."""
    d2 = float(x @ x)
    if not r * r < d2 < R * R:
        return np.zeros(3)
    return (R * R - r * r) * (d2 - R * R) / (d2 - r * r) ** 3 * x


def fd_grad(f, p, h):
    """Central-difference gradient of scalar f at p (any shape)."""
    grad = np.zeros_like(p)
    for idx in np.ndindex(p.shape):
        e = np.zeros_like(p)
        e[idx] = h
        grad[idx] = (f(p + e) - f(p - e)) / (2 * h)
    return grad


def sphere_points(k):
    """k nearly uniform unit vectors (Fibonacci lattice), spacing ~ sqrt(4 pi / k)."""
    i = np.arange(k) + 0.5
    z = 1 - 2 * i / k
    ang = np.pi * (1 + 5**0.5) * i
    s = np.sqrt(1 - z * z)
    return np.stack([s * np.cos(ang), s * np.sin(ang), z], axis=1)


# ------------------------------------------------------------------ U and g


@pytest.mark.parametrize("r, R", RADII)
def test_avoidance_matches_formula(r, R):
    rng = np.random.default_rng(0)
    d = np.concatenate([rng.uniform(0, 2 * R, 500), [0.0, r, R, r * (1 + 1e-12), R * (1 - 1e-12)]])
    U = avoidance(d, r, R)
    ref = np.array([U_ref(x, r, R) for x in d])
    np.testing.assert_allclose(U, ref, rtol=1e-13, atol=0)
    assert np.all(U[d >= R] == 0.0) and np.all(np.isinf(U[d <= r]))
    assert np.all(U[(d > r) & (d < R)] > 0)
    # shapes are kept
    assert avoidance(d.reshape(5, -1), r, R).shape == (5, d.size // 5)


@pytest.mark.parametrize("r, R", RADII)
def test_avoidance_blows_up_at_r(r, R):
    """U(r + e) ~ ((R^2 - r^2)/(2 r e))^2: -> inf as e -> 0+, growing 100x per decade of e."""
    eps = 10.0 ** -np.arange(2, 11)
    U = avoidance(r * (1 + eps), r, R)
    assert np.all(np.diff(U) > 0)
    ratio = U[1:] / U[:-1]
    np.testing.assert_allclose(ratio[3:], 100.0, rtol=1e-3)
    assert U[-1] > 1e15
    # and decreases monotonically to 0 on (r, R)
    d = np.linspace(r, R, 1000)[1:]
    assert np.all(np.diff(avoidance(d, r, R)) < 0)
    assert avoidance(np.array([R]), r, R)[0] == 0.0


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("r, R", RADII)
def test_g_is_quarter_gradient_of_U(seed, r, R):
    """g(x) = grad_x U(|x|) / 4 by central differences at 200 random x with
    r + 5% (R - r) < |x| < R - 1e-4 (U'' jumps at R, so FD points straddling R are excluded).
    h = 1e-6 |x|: the FD error, relative to |grad U|, is below ~1e-7 there; rtol 1e-5."""
    rng = np.random.default_rng(seed)
    n = 200
    dirs = rng.normal(size=(n, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    d = rng.uniform(r + 0.05 * (R - r), R - 1e-4, n)
    x = dirs * d[:, None]
    g = avoidance_g(x, r, R)
    for k in range(n):
        h = 1e-6 * d[k]
        fd = fd_grad(lambda y: avoidance(np.linalg.norm(y), r, R)[()], x[k], h)
        np.testing.assert_allclose(4 * g[k], fd, rtol=1e-5, atol=1e-5 * np.abs(fd).max())
        # d^2 - R^2 cancels to relative error ~eps R / (R - d) <= ~1e-11 for R - d >= 1e-4;
        # the two evaluations differ in how they round it
        np.testing.assert_allclose(g[k], g_ref(x[k], r, R), rtol=1e-10)
    # g points towards the origin (repulsion from the other body is -g) and vanishes at R
    assert np.all(np.einsum("ij,ij->i", g, x) < 0)
    outside = dirs * rng.uniform(R, 3 * R, (n, 1))
    np.testing.assert_array_equal(avoidance_g(outside, r, R), 0.0)
    near_R = dirs * (R * (1 - 1e-9))
    assert np.abs(avoidance_g(near_R, r, R)).max() < 1e-6


# ------------------------------------------------------------------ obstacles


@pytest.mark.parametrize("seed", SEEDS)
def test_closest_obstacle_point_is_on_sphere_and_closest(seed):
    """pt = mu p + (1 - mu) o (SPEC 4) against a brute-force minimum over 200k sphere points.

    The nearest sample lies within arc delta <~ s rho of the true closest point (s =
    sqrt(4 pi / 200k) ~ 8e-3), where |p - x| exceeds the minimum d0 by at most
    sqrt(d0^2 + (D / rho) delta^2) - d0 <= sqrt(D / rho) delta, D = |p - o|; that is the bound."""
    rng = np.random.default_rng(seed)
    K, n = 3, 8
    centres = rng.normal(size=(K, 3)) * 3
    radii = rng.uniform(0.3, 1.5, K)
    # bodies outside and inside the spheres
    p = centres[rng.integers(0, K, n)] + rng.normal(size=(n, 3)) * 1.5
    pt = closest_obstacle_points(p, centres, radii)
    assert pt.shape == (n, K, 3)
    S = sphere_points(200_000)
    for k in range(K):
        np.testing.assert_allclose(np.linalg.norm(pt[:, k] - centres[k], axis=1), radii[k],
                                   rtol=1e-14)
        surf = centres[k] + radii[k] * S
        for i in range(n):
            d_formula = np.linalg.norm(p[i] - pt[i, k])
            d_sampled = np.linalg.norm(surf - p[i], axis=1).min()
            assert d_formula <= d_sampled + 1e-12
            D = np.linalg.norm(p[i] - centres[k])
            spacing = np.sqrt(4 * np.pi / len(S)) * radii[k]
            assert d_sampled - d_formula < np.sqrt(max(D / radii[k], 1.0)) * spacing
            # and it is |(|p - o| - rho)|, the signed distance of obstacle_distances
            sd = obstacle_distances(p[i:i + 1], centres[k:k + 1], radii[k:k + 1])[0, 0]
            np.testing.assert_allclose(d_formula, abs(sd), rtol=1e-12, atol=1e-14)
    # batched leading shape
    pt2 = closest_obstacle_points(np.stack([p, p + 1]), centres, radii)
    assert pt2.shape == (2, n, K, 3)
    np.testing.assert_array_equal(pt2[0], pt)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("r, R", [(0.2, 0.6), (0.5, 2.0)])
def test_obstacle_gradient_with_pt_frozen_is_exact(seed, r, R):
    """SPEC 4: d/dp U(|p - pt|) with pt held constant equals d/dp U(|p - o| - rho), the true
    gradient of the obstacle term, at bodies within the avoidance shell r + 5% < |p - pt| < R."""
    rng = np.random.default_rng(seed)
    o = rng.normal(size=3)
    rho = rng.uniform(0.3, 2.0)
    for _ in range(30):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        p = o + u * (rho + rng.uniform(r + 0.05 * (R - r), R - 1e-3))
        pt = closest_obstacle_points(p[None], o[None], [rho])[0, 0]
        analytic = 4 * avoidance_g(p - pt, r, R)
        h = 1e-6
        true = fd_grad(lambda y: avoidance(np.linalg.norm(y - o) - rho, r, R)[()], p, h)
        frozen = fd_grad(lambda y, pt=pt: avoidance(np.linalg.norm(y - pt), r, R)[()], p, h)
        scale = np.abs(true).max()
        np.testing.assert_allclose(analytic, true, rtol=0, atol=1e-5 * scale)
        np.testing.assert_allclose(frozen, true, rtol=0, atol=1e-5 * scale)


# ------------------------------------------------------------------ V_c and its shares


def symmetric_weights(rng, n):
    W = np.zeros((n, n))
    W[np.arange(n), (np.arange(n) + 1) % n] = rng.uniform(0.2, 2.0, n)
    extra = rng.random((n, n)) < 0.3
    W[extra] = rng.uniform(0.2, 2.0, extra.sum())
    W = np.maximum(W, W.T)
    np.fill_diagonal(W, 0.0)
    return W


def phi_ref(M):
    return 0.25 * ((np.eye(3) - M) ** 2).sum()


def share_ref(i, p, R, d, W, r, Ra, centres, radii, c_att):
    """SPEC 6, one body: V_i written term by term."""
    z = p + d
    n = len(p)
    V = 0.0
    for j in range(n):
        V += 0.5 * W[i, j] * np.sum((z[i] - z[j]) ** 2)
        V += 0.5 * c_att * W[i, j] * phi_ref(R[i].T @ R[j])
        if j != i:
            V += 0.25 * U_ref(np.linalg.norm(p[i] - p[j]), r, Ra)
    for o, rho in zip(centres, radii):
        pt = o + rho * (p[i] - o) / np.linalg.norm(p[i] - o)
        V += 0.5 * U_ref(np.linalg.norm(p[i] - pt), r, Ra)
    return V


def scene(seed, n=6, K=2, r=0.2, Ra=0.6):
    """Random poses with every pair and body-obstacle gap > 1.3 r, and at least two pairs and one
    body-obstacle gap inside the avoidance shell (so every term of V_c is active)."""
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-1.0, 1.0, (K, 3))
    radii = rng.uniform(0.2, 0.5, K)
    while True:
        p = rng.uniform(-1.2, 1.2, (n, 3))
        dd = np.linalg.norm(p[:, None] - p[None], axis=-1)[np.triu_indices(n, 1)]
        gap = obstacle_distances(p, centres, radii)
        if dd.min() > 1.3 * r and gap.min() > 1.3 * r and (dd < Ra).sum() >= 2 \
                and (gap < Ra).sum() >= 1:
            break
    R = random_rotations(rng, n)
    d = rng.normal(size=(n, 3))
    W = symmetric_weights(rng, n)
    return p, R, d, W, centres, radii, r, Ra


@pytest.mark.parametrize("seed", SEEDS)
def test_shares_match_spec_and_sum_to_V_c(seed):
    p, R, d, W, centres, radii, r, Ra = scene(seed)
    c_att = 1.7
    V = potential_shares(p, R, d, W, r=r, R_avoid=Ra, centres=centres, radii=radii, c_att=c_att)
    n = len(p)
    ref = np.array([share_ref(i, p, R, d, W, r, Ra, centres, radii, c_att) for i in range(n)])
    np.testing.assert_allclose(V, ref, rtol=1e-12)
    # V_c = z^T (L kron I) z + c_att/2 sum w phi + 1/4 sum_{i != j} U_ij + 1/2 sum_ik U_ik
    z = (p + d).ravel()
    L = np.diag(W.sum(1)) - W
    Vc = z @ np.kron(L, np.eye(3)) @ z
    Vc += 0.5 * c_att * sum(W[i, j] * phi_ref(R[i].T @ R[j]) for i in range(n) for j in range(n))
    Vc += 0.25 * sum(U_ref(np.linalg.norm(p[i] - p[j]), r, Ra)
                     for i in range(n) for j in range(n) if i != j)
    Vc += 0.5 * sum(U_ref(np.linalg.norm(p[i] - o) - rho, r, Ra)
                    for i in range(n) for o, rho in zip(centres, radii))
    np.testing.assert_allclose(V.sum(), Vc, rtol=1e-12)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("n", [2, 5, 12])
def test_position_term_is_laplacian_quadratic_form(seed, n):
    """For symmetric W: sum_i 1/2 sum_j w_ij |z_i - z_j|^2 = z^T (L kron I) z (SPEC 6)."""
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3)) * 3
    d = rng.normal(size=(n, 3))
    W = symmetric_weights(rng, n)
    R = random_rotations(rng, n)
    V = potential_shares(p, R, d, W, r=0.1, R_avoid=0.2, c_att=0.0, collisions=False)
    z = (p + d).ravel()
    L = np.diag(W.sum(1)) - W
    np.testing.assert_allclose(V.sum(), z @ np.kron(L, np.eye(3)) @ z, rtol=1e-12)


@pytest.mark.parametrize("seed", SEEDS)
def test_attitude_term(seed):
    """The share's attitude part is c_att/2 sum_j w_ij phi(R_i^T R_j), phi = 1 - cos(angle)."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    n = 7
    p = rng.normal(size=(n, 3))
    R = random_rotations(rng, n)
    W = rng.uniform(0, 1, (n, n)) * (rng.random((n, n)) < 0.5)  # directed is fine for V_i
    np.fill_diagonal(W, 0)
    kw = dict(r=0.1, R_avoid=0.2, collisions=False)
    V2 = potential_shares(p, R, np.zeros((n, 3)), W, c_att=2.5, **kw)
    V0 = potential_shares(p, R, np.zeros((n, 3)), W, c_att=0.0, **kw)
    ang = np.array([[Rotation.from_matrix(R[i].T @ R[j]).magnitude() for j in range(n)]
                    for i in range(n)])
    np.testing.assert_allclose(V2 - V0, 1.25 * (W * (1 - np.cos(ang))).sum(1), rtol=1e-11,
                               atol=1e-14)


@pytest.mark.parametrize("seed", SEEDS)
def test_shares_cap_and_collision_flags(seed):
    p, R, d, W, centres, radii, r, Ra = scene(seed)
    kw = dict(r=r, R_avoid=Ra, centres=centres, radii=radii)
    # without avoidance terms the shares drop exactly the U parts
    V = potential_shares(p, R, d, W, **kw)
    V_nc = potential_shares(p, R, d, W, r=r, R_avoid=Ra, collisions=False)
    n = len(p)
    U_pairs = sum(0.25 * U_ref(np.linalg.norm(p[0] - p[j]), r, Ra) for j in range(1, n))
    U_obs = sum(0.5 * U_ref(np.linalg.norm(p[0] - o) - rho, r, Ra)
                for o, rho in zip(centres, radii))
    np.testing.assert_allclose(V[0] - V_nc[0], U_pairs + U_obs, rtol=1e-10, atol=1e-12)
    # a body inside an obstacle, and two bodies in collision, get an infinite (uncapped) share
    # and a finite one at the cap
    q = p.copy()
    q[0] = centres[0]
    q[1] = q[2] + [r / 2, 0, 0]
    Vin = potential_shares(q, R, d, W, **kw)
    assert np.isinf(Vin[0]) and np.isinf(Vin[1]) and np.isinf(Vin[2])
    Vcap = potential_shares(q, R, d, W, u_cap=50.0, **kw)
    assert np.all(np.isfinite(Vcap))
    # batched leading shape equals the per-env result
    Vb = potential_shares(np.stack([p, q]), np.stack([R, R]), d, W, u_cap=50.0, **kw)
    np.testing.assert_allclose(Vb[0], potential_shares(p, R, d, W, u_cap=50.0, **kw), rtol=1e-15)
    np.testing.assert_allclose(Vb[1], Vcap, rtol=1e-15)


@pytest.mark.parametrize("seed", SEEDS)
def test_position_gradient_is_gradient_of_V_c(seed):
    """grad_{p_i} sum_j V_j by central differences (symmetric graph, obstacles, collisions on, all
    gaps > 1.3 r). h = 1e-6: |V'''| <~ 1e7 there, so FD error <~ 1e-5 + 1e-8 absolute against
    gradients of size 1e1..1e4; atol 1e-6 of the largest component plus rtol 1e-6."""
    p, R, d, W, centres, radii, r, Ra = scene(seed)
    kw = dict(r=r, R_avoid=Ra, centres=centres, radii=radii)
    G = position_gradient(p, d, W, **kw)
    fd = fd_grad(lambda q: potential_shares(q, R, d, W, **kw).sum(), p, 1e-6)
    np.testing.assert_allclose(G, fd, rtol=1e-6, atol=1e-6 * np.abs(fd).max())
    # batched leading shape
    Gb = position_gradient(np.stack([p, p]), d, W, **kw)
    np.testing.assert_allclose(Gb[1], G, rtol=1e-15)


@pytest.mark.parametrize("seed", SEEDS)
def test_controller_5_4_is_minus_half_K_gradient(seed):
    """SPEC 5.4 with v_c = 0: R_i v_i = -K [sum_j w_ij (z_i - z_j) + sum_{near j} g(p_i - p_j)
    + sum_{near k} g(p_i - pt_ik)], written out here term by term, equals -(K/2) grad_{p_i} V_c;
    so V_c decreases along it: dV_c/dt = -1/2 sum_i grad_i^T K grad_i <= 0 for K + K^T > 0."""
    p, R, d, W, centres, radii, r, Ra = scene(seed)
    rng = np.random.default_rng(seed + 100)
    n = len(p)
    z = p + d
    A = rng.normal(size=(3, 3))
    Ks = [2.0 * np.eye(3), np.eye(3) + 0.4 * (A - A.T) + 0.1 * A @ A.T]  # PD symmetric part
    G = position_gradient(p, d, W, r=r, R_avoid=Ra, centres=centres, radii=radii)
    for K in Ks:
        for i in range(n):
            s = sum(W[i, j] * (z[i] - z[j]) for j in range(n))
            s = s + sum(g_ref(p[i] - p[j], r, Ra) for j in range(n)
                        if j != i and r < np.linalg.norm(p[i] - p[j]) < Ra)
            for o, rho in zip(centres, radii):
                pt = o + rho * (p[i] - o) / np.linalg.norm(p[i] - o)
                if r < np.linalg.norm(p[i] - pt) < Ra:
                    s = s + g_ref(p[i] - pt, r, Ra)
            v_body = R[i].T @ (-K @ s)
            np.testing.assert_allclose(R[i] @ v_body, -0.5 * K @ G[i], rtol=1e-12,
                                       atol=1e-12 * np.abs(G).max())
        dV = sum(G[i] @ (-0.5 * K @ G[i]) for i in range(n))
        assert dV < 0
