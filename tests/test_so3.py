"""SO(3)/SE(3) maps of envs.core.so3 against their definitions (SPEC 1, 2).

Tolerances: entries of rotations and of J are O(1), so the closed forms agree with scipy's expm
(itself accurate to a few eps) to ~10 eps; 1e-14 leaves a factor ~5 of slack. Larger tolerances
are explained where they appear.
"""
from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla
from scipy.spatial.transform import Rotation
from scipy.stats import kstest

from envs.core.so3 import (
    exp_so3, hat, left_jacobian, log_so3, phi, random_rotations, rotation_angle, rotation_defect,
    se3_step, sk, vee,
)

SEEDS = [0, 1, 2, 3]
EPS = np.finfo(float).eps
# tiny angles (inside and just either side of the series switch at 1e-4), moderate, near pi
ANGLES = [0.0, 1e-12, 1e-9, 1e-5, 9.99e-5, 1.001e-4, 1.5e-4, 3e-4, 1e-3, 0.1, 1.0, 2.5,
          np.pi - 1e-4, np.pi - 1e-6, np.pi - 1e-9, np.pi]


def unit(rng, size):
    x = rng.normal(size=(size, 3))
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def twist_matrix(v, w):
    """The se(3) matrix [[hat(w), v], [0, 0]]."""
    X = np.zeros((4, 4))
    X[:3, :3] = hat(w)
    X[:3, 3] = v
    return X


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("shape", [(3,), (7, 3), (2, 5, 3)])
def test_hat_is_cross_and_vee_inverts(seed, shape):
    rng = np.random.default_rng(seed)
    w = rng.normal(size=shape)
    x = rng.normal(size=shape)
    H = hat(w)
    assert H.shape == shape[:-1] + (3, 3)
    np.testing.assert_allclose(np.einsum("...ij,...j->...i", H, x), np.cross(w, x),
                               rtol=0, atol=10 * EPS * np.abs(w).max() * np.abs(x).max())
    np.testing.assert_array_equal(H, -np.swapaxes(H, -1, -2))
    np.testing.assert_array_equal(vee(H), w)
    np.testing.assert_array_equal(sk(H), w)  # sk of a skew matrix is its vee


@pytest.mark.parametrize("seed", SEEDS)
def test_sk_and_phi_of_axis_angle(seed):
    """sk(exp(hat(xi) t)) = sin(t) xi and phi = ||I - R||_F^2 / 4 = 1 - cos t (SPEC 1)."""
    rng = np.random.default_rng(seed)
    t = np.concatenate([rng.uniform(0, np.pi, 200), ANGLES])
    xi = unit(rng, t.size)
    R = Rotation.from_rotvec(xi * t[:, None]).as_matrix()  # built independently of exp_so3
    np.testing.assert_allclose(sk(R), np.sin(t)[:, None] * xi, rtol=0, atol=1e-14)
    frob = 0.25 * ((np.eye(3) - R) ** 2).sum(axis=(1, 2))
    np.testing.assert_allclose(phi(R), frob, rtol=0, atol=1e-14)
    np.testing.assert_allclose(phi(R), 1.0 - np.cos(t), rtol=0, atol=1e-14)


@pytest.mark.parametrize("t", ANGLES + [4.0, 10.0])
def test_exp_so3_matches_expm(t):
    """Against scipy's expm for t <= pi. Above pi expm's scaling-and-squaring itself errs by
    ~3e-14 (measured against 30-digit mpmath at t = 4), so there the reference is scipy's
    quaternion-based Rotation.from_rotvec (accurate to ~2 eps at any angle)."""
    rng = np.random.default_rng(int(t * 1e6) % 2**32)
    w = unit(rng, 16) * t
    E = exp_so3(w)
    if t <= np.pi:
        ref = np.stack([sla.expm(hat(wk)) for wk in w])
        np.testing.assert_allclose(E, ref, rtol=0, atol=1e-14)
    np.testing.assert_allclose(E, Rotation.from_rotvec(w).as_matrix(), rtol=0, atol=4e-15)
    assert rotation_defect(E).max() < 1e-14
    # batched shape is kept and the whole batch equals the per-row result
    E2 = exp_so3(w.reshape(4, 4, 3))
    np.testing.assert_array_equal(E2.reshape(16, 3, 3), E)


def test_exp_so3_exact_zero_is_identity():
    np.testing.assert_array_equal(exp_so3(np.zeros(3)), np.eye(3))
    np.testing.assert_array_equal(left_jacobian(np.zeros((2, 3))),
                                  np.broadcast_to(np.eye(3), (2, 3, 3)))


def _gauss_jacobian(u, nodes=30):
    """J(u) = int_0^1 exp(hat(u s)) ds by 30-point Gauss-Legendre; the integrand by scipy's
    Rotation.from_rotvec (independent of exp_so3, and accurate above pi where expm is not).

    The integrand is entire and |u| <= 10 here, so the rule is exact to rounding."""
    x, wq = np.polynomial.legendre.leggauss(nodes)
    s = 0.5 * (x + 1.0)
    E = Rotation.from_rotvec(u[None, :] * s[:, None]).as_matrix()
    return np.einsum("k,kij->ij", 0.5 * wq, E)


@pytest.mark.parametrize("t", ANGLES + [4.0, 10.0])
def test_left_jacobian_is_integral_of_exp(t):
    rng = np.random.default_rng(int(t * 1e6) % 2**32 + 7)
    u = unit(rng, 6) * t
    J = left_jacobian(u)
    ref = np.stack([_gauss_jacobian(uk) for uk in u])
    # |J| grows like t at most; 3e-15 * (1 + t) is ~15 eps per unit of norm
    np.testing.assert_allclose(J, ref, rtol=0, atol=3e-15 * (1.0 + t) + 1e-15)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("scale", [1e-6, 1e-3, 0.3, 1.5])
def test_se3_step_is_exact_screw_motion(seed, scale):
    """g @ expm([[hat(w), v], [0, 0]] dt) equals se3_step (SPEC 2), batched and scalar.

    The largest scale gives |w dt| ~ 2 rad, below where expm loses digits (see above)."""
    rng = np.random.default_rng(seed)
    n = 12
    R = random_rotations(rng, n)
    p = rng.normal(size=(n, 3)) * 5
    v = rng.normal(size=(n, 3)) * scale
    w = rng.normal(size=(n, 3)) * scale
    dt = 0.7
    R_in, p_in = R.copy(), p.copy()
    R1, p1 = se3_step(R, p, v, w, dt)
    np.testing.assert_array_equal(R, R_in)  # inputs are not modified
    np.testing.assert_array_equal(p, p_in)
    for i in range(n):
        g = np.eye(4)
        g[:3, :3] = R[i]
        g[:3, 3] = p[i]
        ref = g @ sla.expm(twist_matrix(v[i], w[i]) * dt)
        np.testing.assert_allclose(R1[i], ref[:3, :3], rtol=0, atol=1e-14)
        # |p| ~ 5..15: the sum p + R J v dt rounds at ~eps |p|
        np.testing.assert_allclose(p1[i], ref[:3, 3], rtol=0, atol=1e-14 * (1 + np.abs(p[i]).max()))
        R1i, p1i = se3_step(R[i], p[i], v[i], w[i], dt)
        np.testing.assert_array_equal(R1i, R1[i])
        np.testing.assert_array_equal(p1i, p1[i])


@pytest.mark.parametrize("t", [5e-5, 9.99e-5, 1.001e-4, 2e-4, 5e-4, 0.5, 3.0])
def test_se3_step_kernel_translation_uses_accurate_jacobian(t):
    """The numba kernel's p + R J(w dt) v dt with O(1) v and |w dt| = t around the series switch
    (1e-4), where (1 - cos t)/t^2 in direct form lost ~3e-13 of J; reference J by quadrature."""
    rng = np.random.default_rng(int(t * 1e7))
    R = random_rotations(rng, 5)
    p = np.zeros((5, 3))
    v = rng.normal(size=(5, 3))
    dt = 0.5
    w = unit(rng, 5) * t / dt
    _, p1 = se3_step(R, p, v, w, dt)
    for i in range(5):
        ref = R[i] @ _gauss_jacobian(w[i] * dt) @ v[i] * dt
        np.testing.assert_allclose(p1[i], ref, rtol=0, atol=4e-15 * (1 + np.abs(v[i]).max()))


def _rodrigues_mp(u):
    """exp(hat(u)) = I + (sin t / t) hat(u) + ((1 - cos t) / t^2) hat(u)^2 in 40-digit mpmath
    from the float entries of ``u``, rounded once to float64 (a reference exact to 1/2 ulp)."""
    mpmath = pytest.importorskip("mpmath")  # sympy's, which torch brings

    with mpmath.workdps(40):
        x, y, z = (mpmath.mpf(float(c)) for c in u)
        H = mpmath.matrix([[0, -z, y], [z, 0, -x], [-y, x, 0]])
        t = mpmath.sqrt(x * x + y * y + z * z)
        E = mpmath.eye(3) + (mpmath.sin(t) / t) * H + ((1 - mpmath.cos(t)) / t**2) * (H * H)
        return np.array([[float(E[r, c]) for c in range(3)] for r in range(3)])


@pytest.mark.parametrize("t", [1e-5, 5e-5, 8e-5, 9.99e-5, 1.001e-4, 3e-4])
def test_se3_step_kernel_rotation_is_rodrigues_to_rounding_near_the_series_switch(t):
    """The numba kernel's R exp(hat(w dt)) with |w dt| = t on both sides of the series switch
    (1e-4), against Rodrigues' formula in 40-digit arithmetic. From R = I the step returns
    exp(hat(u)) itself: its entries are I + O(t), so each rounds to within 1/2 ulp of 1
    (1.1e-16; measured at most that); 5e-16 bounds them. A series a = sin t / t off in its t^2
    term (e.g. 1 - t^2/5 for 1 - t^2/6) errs by t^3/30 in the off-diagonal entries: 4e-15 at
    t = 5e-5, 3e-14 just below 1e-4. From a random R the product's rounding adds ~3 eps: 4e-15
    there."""
    rng = np.random.default_rng(int(t * 1e8) + 3)
    n = 8
    dt = 0.25
    w = unit(rng, n) * (t / dt)
    v = rng.normal(size=(n, 3))
    u = w * dt  # the kernel's own product, so the reference sees the same angle bits
    ref = np.stack([_rodrigues_mp(uk) for uk in u])
    E, _ = se3_step(np.tile(np.eye(3), (n, 1, 1)), np.zeros((n, 3)), v, w, dt)
    np.testing.assert_allclose(E, ref, rtol=0, atol=5e-16)
    R = random_rotations(rng, n)
    R1, _ = se3_step(R, np.zeros((n, 3)), v, w, dt)
    np.testing.assert_allclose(R1, R @ ref, rtol=0, atol=4e-15)


def test_se3_step_broadcasts_common_twist():
    rng = np.random.default_rng(5)
    R = random_rotations(rng, 6).reshape(2, 3, 3, 3)
    p = rng.normal(size=(2, 3, 3))
    v, w = rng.normal(size=3), rng.normal(size=3)
    R1, p1 = se3_step(R, p, v, w, 0.1)
    R2, p2 = se3_step(R, p, np.broadcast_to(v, p.shape), np.broadcast_to(w, p.shape), 0.1)
    assert R1.shape == (2, 3, 3, 3) and p1.shape == (2, 3, 3)
    np.testing.assert_array_equal(R1, R2)
    np.testing.assert_array_equal(p1, p2)


@pytest.mark.parametrize("seed", [0, 1])
def test_rotation_stays_orthonormal_over_100k_steps(seed):
    """No truncation drift: after 1e5 random steps (per-step angles up to ~1.6 rad) R is still a
    rotation to rounding. Measured (seed 0, 64 bodies): the defect |R^T R - I|, |det R - 1| grows
    linearly at ~3e-18 per step (median 3.0e-13, max 1.4e-12 at 1e5 steps; median 1.3e-12 at 4e5),
    an isotropic scale bias of ~0.02 eps per product that conjugation cannot average out. The
    bound 5e-12 is ~3x the measured maximum; a truncated or Euler step would be off by >1e-3."""
    rng = np.random.default_rng(seed)
    n, steps, dt = 64, 100_000, 0.05
    R = random_rotations(rng, n)
    p = np.zeros((n, 3))
    # a fixed pool of random twists, cycled with a random stride, keeps the loop cheap
    pool_v = rng.normal(size=(1000, n, 3))
    pool_w = rng.normal(size=(1000, n, 3)) * rng.uniform(0, 20, size=(1000, n, 1))
    idx = rng.integers(0, 1000, size=steps)
    for k in idx:
        R, p = se3_step(R, p, pool_v[k], pool_w[k], dt)
    assert np.all(np.isfinite(p))
    defect = rotation_defect(R)
    assert defect.max() < 5e-12, defect.max()


@pytest.mark.parametrize("seed", SEEDS)
def test_nonholonomic_velocity_stays_nonholonomic(seed):
    """v = (v_x, 0, 0) with any w: along the exact screw motion, dp/ds = R(s) v at every instant
    (SPEC 2), so the body-frame velocity has no y, z part. Checked by central differences of
    p(s) = se3_step(..., s) at interior times; h = 1e-5 gives O(h^2 |v||w|^2) ~ 1e-9 truncation
    plus eps |p| / h ~ 1e-10 rounding; the bound 1e-8 is relative to |v| ~ 1."""
    rng = np.random.default_rng(seed)
    R0 = random_rotations(rng, 1)[0]
    p0 = rng.normal(size=3)
    v = np.array([rng.uniform(0.5, 2.0), 0.0, 0.0])
    w = rng.normal(size=3) * 2.0
    dt, h = 0.5, 1e-5
    for s in np.linspace(0.05, dt - 0.05, 7):
        Rs, _ = se3_step(R0, p0, v, w, s)
        _, pp = se3_step(R0, p0, v, w, s + h)
        _, pm = se3_step(R0, p0, v, w, s - h)
        body_vel = Rs.T @ (pp - pm) / (2 * h)
        np.testing.assert_allclose(body_vel, v, rtol=0, atol=1e-8)
        # the forbidden directions (body y, z: m = 2) see no velocity
        assert abs(body_vel[1]) < 1e-8 and abs(body_vel[2]) < 1e-8

    # the step displacement is R0 J(w dt) v dt: along R0's body x only when w = 0
    _, p1 = se3_step(R0, p0, v, np.zeros(3), dt)
    disp = R0.T @ (p1 - p0)
    np.testing.assert_allclose(disp, v * dt, rtol=0, atol=1e-15 * (1 + np.abs(p0).max()))
    _, p1 = se3_step(R0, p0, v, w, dt)
    disp = R0.T @ (p1 - p0)
    np.testing.assert_allclose(disp, left_jacobian(w * dt) @ v * dt, rtol=0, atol=1e-14)
    # with w off the x axis the chord leaves body x (the arc bends): |y, z part| is O(|w| dt |v| dt)
    w_perp = np.linalg.norm(w[1:])
    assert np.linalg.norm(disp[1:]) > 0.1 * w_perp * dt * v[0] * dt


@pytest.mark.parametrize("t", [0.0, 1e-12, 1e-8, 1e-4, 0.5, 1.5, np.pi / 2, 3.0,
                               np.pi - 1e-4, np.pi - 1e-7, np.pi - 1e-10, np.pi])
def test_rotation_angle_accurate_at_both_ends(t):
    """atan2(|sk R|, (tr R - 1)/2) is good to ~eps absolute over [0, pi]. arccos((tr - 1)/2) would
    lose half the digits at both ends (error ~sqrt(eps) ~ 1e-8)."""
    rng = np.random.default_rng(11)
    xi = unit(rng, 20)
    R = Rotation.from_rotvec(xi * t).as_matrix()
    ang = rotation_angle(R)
    np.testing.assert_allclose(ang, t, rtol=1e-12, atol=4e-15 * max(1.0, t))
    # relative angle of pairs agrees too
    Ra = random_rotations(rng, 20)
    np.testing.assert_allclose(rotation_angle(np.swapaxes(Ra, 1, 2) @ Ra @ R), t,
                               rtol=1e-9, atol=2e-14)


@pytest.mark.parametrize("seed", SEEDS)
def test_log_so3_inverts_exp(seed):
    rng = np.random.default_rng(seed)
    w = unit(rng, 50) * rng.uniform(0, np.pi - 1e-3, (50, 1))
    np.testing.assert_allclose(log_so3(exp_so3(w)), w, rtol=0, atol=1e-12)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("max_angle", [0.0, 0.3, np.pi / 4, np.pi])
def test_random_rotations_3d(seed, max_angle):
    rng = np.random.default_rng(seed)
    R = random_rotations(rng, 2000, max_angle)
    assert R.shape == (2000, 3, 3)
    assert rotation_defect(R).max() < 1e-14
    ang = rotation_angle(R)
    assert ang.max() <= max_angle + 1e-12
    if max_angle > 0:
        # angle uniform on [0, max_angle]; the seed is fixed, so this is deterministic
        assert kstest(ang / max_angle, "uniform").pvalue > 1e-3
        axes = log_so3(R) / ang[:, None]
        # uniform axis: the mean direction of 2000 unit vectors is ~1/sqrt(2000) ~ 0.02 long
        assert np.linalg.norm(axes.mean(axis=0)) < 0.1
    # same seed, same rotations
    np.testing.assert_array_equal(R, random_rotations(np.random.default_rng(seed), 2000, max_angle))


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("max_angle", [0.3, np.pi])
def test_random_rotations_planar_are_about_z(seed, max_angle):
    rng = np.random.default_rng(seed)
    R = random_rotations(rng, 1000, max_angle, planar=True)
    assert rotation_defect(R).max() < 1e-14
    np.testing.assert_array_equal(R[:, 2, :2], 0.0)
    np.testing.assert_array_equal(R[:, :2, 2], 0.0)
    np.testing.assert_array_equal(R[:, 2, 2], 1.0)
    yaw = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    assert np.abs(yaw).max() <= max_angle + 1e-12
    assert kstest((yaw + max_angle) / (2 * max_angle), "uniform").pvalue > 1e-3


def test_nearest_rotations_is_the_polar_factor_within_tol_and_identity_elsewhere():
    """SPEC 2 keeps R_i in SO(3): near-rotations (defect in (1e-12, tol]) become their polar
    factor (scipy's); exact rotations and matrices beyond tol keep every bit."""
    from scipy.linalg import polar

    from envs.core.so3 import nearest_rotations, random_rotations, rotation_defect

    rng = np.random.default_rng(5)
    R = random_rotations(rng, 40, np.pi)
    near = R + rng.uniform(-3e-7, 3e-7, R.shape)
    far = R + rng.uniform(-1e-3, 1e-3, R.shape)
    mixed = np.concatenate([R, near, far])
    out = nearest_rotations(mixed, 1e-6)
    assert np.array_equal(out[:40], R) and np.array_equal(out[80:], far)
    for a, b in zip(near, out[40:80]):
        assert rotation_defect(b) < 1e-14
        np.testing.assert_allclose(b, polar(a)[0], atol=1e-14)
    assert np.array_equal(mixed[40:80], near)  # the input is not written
