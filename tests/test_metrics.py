"""SPEC 7 errors (envs/core/metrics.py): the pruned diameter kernels return the exact maxima over
all pairs, on clouds built to defeat the pruning, and e_R stays accurate near 0 and near pi."""
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from envs.core.metrics import (
    SMALL_BODIES,
    _diameter,
    _diameter_dense,
    errors_env,
    errors_env_parallel,
    errors_env_small,
    errors_env_small_ws,
    errors_workspace,
    is_synchronized,
    sync_errors,
    sync_errors_dense,
)
from envs.core.pair_distance import _quat
from envs.core.so3 import exp_so3, random_rotations


def quats(R):
    q = np.empty((len(R), 4))
    for i, Ri in enumerate(R):
        _quat(np.ascontiguousarray(Ri), q[i])
    return q


def small_errors(p, R):
    n = len(p)
    return errors_env_small(np.ascontiguousarray(p, dtype=float),
                            np.ascontiguousarray(R, dtype=float), np.zeros((n, 3)),
                            errors_workspace(n))


def check_positions(z):
    """Pruned == every-pair maximum of the same distance, bit for bit; == numpy within 1e-12.
    Up to SMALL_BODIES points the few-bodies kernel's errors give the same bits."""
    z = np.ascontiguousarray(z, dtype=float)
    got = _diameter(z, False)
    assert got == _diameter_dense(z, False)
    if len(z) <= SMALL_BODIES:
        assert small_errors(z, np.tile(np.eye(3), (len(z), 1, 1)))[0] == got
    ref = np.linalg.norm(z[:, None] - z[None], axis=-1).max() if len(z) > 1 else 0.0
    assert abs(got - ref) <= 1e-12 * max(1.0, ref)


def check_attitudes(R):
    R = np.ascontiguousarray(R, dtype=float)
    q = quats(R)
    got = _diameter(q, True)
    assert got == _diameter_dense(q, True)
    if len(R) <= SMALL_BODIES:
        assert small_errors(np.zeros((len(R), 3)), R)[1] == got
    _, ref = sync_errors_dense(np.zeros((len(R), 3)), R, np.zeros((len(R), 3)))
    assert abs(got - ref) <= 1e-12 * max(1.0, ref)
    return got


def sphere(rng, n, d=3):
    x = rng.normal(size=(n, d))
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def position_clouds():
    rng = np.random.default_rng(0)
    for n in (2, 3, 31, 32, 33, 100, 400):
        yield f"gaussian n={n}", rng.normal(size=(n, 3))
    yield "cube", rng.uniform(-1, 1, (500, 3))
    yield "ball", sphere(rng, 500) * rng.uniform(0, 1, (500, 1)) ** (1 / 3)
    # adversarial for centre-based pruning: every point at the same distance from the centre
    yield "points on a sphere", sphere(rng, 300) * 7.0
    ring = np.zeros((300, 3))
    ang = rng.uniform(0, 2 * np.pi, 300)
    ring[:, 0], ring[:, 1] = np.cos(ang), np.sin(ang)
    yield "ring", ring + [3.0, -2.0, 1.0]
    blob = rng.normal(0, 0.01, (300, 3))
    blob[0] = [50.0, 0.0, 0.0]
    yield "one far outlier", blob
    two = rng.normal(0, 0.1, (300, 3))
    two[150:] += [0.0, 9.0, 0.0]
    yield "two clusters", two
    yield "identical points", np.tile([1.5, -2.0, 0.25], (200, 1))
    yield "tiny spread far from the origin", 1e3 + rng.normal(0, 1e-9, (200, 3))
    yield "collinear", np.outer(rng.uniform(-1, 1, 200), [1.0, 2.0, 3.0])


@pytest.mark.parametrize("name,z", list(position_clouds()), ids=[c[0] for c in position_clouds()])
def test_position_diameter_is_exact(name, z):
    check_positions(z)


def attitude_clouds():
    rng = np.random.default_rng(1)
    for n in (2, 5, 32, 33, 200):
        yield f"within pi/4 n={n}", random_rotations(rng, n, np.pi / 4)
    yield "uniform (spread)", Rotation.random(400, random_state=2).as_matrix()
    yield "spread to near pi", random_rotations(rng, 300, np.pi - 1e-3)
    # adversarial for the compact path: every attitude the same angle from the identity
    axes = sphere(rng, 300)
    yield "on an angle-0.6 sphere", exp_so3(0.6 * axes)
    yield "on an angle-1.2 sphere", exp_so3(1.2 * axes)
    half = np.concatenate([np.tile(np.eye(3), (60, 1, 1)),
                           np.tile(exp_so3(np.array([np.pi, 0.0, 0.0])), (60, 1, 1))])
    yield "two clusters a half-turn apart (many exact ties)", half
    yield "identical", np.tile(exp_so3(np.array([0.3, -0.2, 0.1])), (100, 1, 1))
    yield "around the compact/spread switch", random_rotations(rng, 150, np.pi / 2 - 0.02)
    # the first attitude is the compact test's pivot: all within pi/2 - 0.03 of it is compact,
    # yet pairs reach nearly pi apart
    wide = random_rotations(rng, 150, np.pi / 2 - 0.03)
    wide[0] = np.eye(3)
    yield "compact path, pairs nearly pi apart", wide
    yield "planar yaws", random_rotations(rng, 150, np.pi, planar=True)
    # the few-bodies screen switches from |q_a . q_b| to the fold's |q_a - s q_b|^2 when the
    # largest angle falls below ~0.028 rad: both sides, and near-ties at a large angle (pairs
    # within 1e-13 rad of one another, far inside the dot screen's margin)
    yield "around the few-bodies screen's switch, below", random_rotations(rng, 32, 0.0135)
    yield "around the few-bodies screen's switch, above", random_rotations(rng, 32, 0.0200)
    jitter = exp_so3(1e-13 * rng.normal(size=(32, 3)))
    pair = np.stack([np.eye(3), exp_so3(np.array([0.0, 2.0, 0.0]))])
    yield "near-ties at 2 rad", np.einsum("nab,nbc->nac", pair[np.arange(32) % 2], jitter)


@pytest.mark.parametrize("name,R", list(attitude_clouds()), ids=[c[0] for c in attitude_clouds()])
def test_attitude_diameter_is_exact(name, R):
    check_attitudes(R)


@pytest.mark.parametrize("name,R", list(attitude_clouds()), ids=[c[0] for c in attitude_clouds()])
def test_few_bodies_errors_are_the_pruned_ones_bit_for_bit(name, R):
    """errors_env_small (and errors_env_small_ws, which the few-bodies kernels call) ==
    errors_env on every cloud's first n rows."""
    rng = np.random.default_rng(7)
    for n in sorted({m for m in (1, 2, 3, 7, SMALL_BODIES) if m <= len(R)}):
        Rn = np.ascontiguousarray(R[:n])
        p = rng.normal(size=(n, 3)) * rng.uniform(1e-9, 1e3)
        off = rng.normal(size=(n, 3))
        ref = errors_env(p, Rn, off, np.empty((n, 4)), np.empty((n, 3)))
        assert errors_env_small(p, Rn, off, errors_workspace(n)) == ref
        assert errors_env_small_ws(p, Rn, off, errors_workspace(n)) == ref
    if len(R) > SMALL_BODIES:  # beyond its bodies, with a workspace that has no pair scratch
        n = min(len(R), SMALL_BODIES + 8)
        Rn = np.ascontiguousarray(R[:n])
        p = rng.normal(size=(n, 3))
        off = rng.normal(size=(n, 3))
        ref = errors_env(p, Rn, off, np.empty((n, 4)), np.empty((n, 3)))
        assert errors_workspace(n)[-1].size == 0
        assert errors_env_small(p, Rn, off, errors_workspace(n)) == ref
        with pytest.raises(ValueError, match="no slot per pair"):  # no write past the end
            errors_env_small_ws(p, Rn, off, errors_workspace(n))


@pytest.mark.parametrize("name,R", [c for c in attitude_clouds() if len(c[1]) >= 100],
                         ids=[c[0] for c in attitude_clouds() if len(c[1]) >= 100])
@pytest.mark.parametrize("chunks", [1, 2, 3])
def test_errors_with_the_spread_search_on_threads_are_bit_for_bit(name, R, chunks):
    """errors_env_parallel (a split env's errors: a spread cloud's rows dealt out to threads)
    == errors_env on every large adversarial cloud, near-ties included."""
    n = len(R)
    R = np.ascontiguousarray(R)
    p = np.random.default_rng(8).normal(size=(n, 3))
    off = np.zeros((n, 3))
    ref = errors_env(p, R, off, np.empty((n, 4)), np.empty((n, 3)))
    assert errors_env_parallel(p, R, off, chunks) == ref


def _straddling_cloud(theta, k, turn, order):
    """``k`` identities, then rotations by ``theta`` about the axes at azimuths 0, pi and
    ``pi - phi`` in the xy-plane: their quaternions lie ``a = theta/2`` from the identity's, the
    first two ``2a`` apart (dot ``cos 2a``), the last two with dot
    ``cos^2 a + sin^2 a cos phi = 0`` for ``cos phi = -cot^2 a`` (a rotation angle of pi).
    All turned by ``turn`` and put in ``order``."""
    a = theta / 2
    phi = math.acos(-1.0 / math.tan(a) ** 2) if a > math.pi / 4 else math.pi / 2
    axes = np.array([[math.cos(p), math.sin(p), 0.0] for p in (0.0, math.pi, math.pi - phi)])
    R = np.concatenate([np.tile(np.eye(3), (k, 1, 1)), exp_so3(theta * axes)])
    return np.ascontiguousarray(np.einsum("ab,nbc->nac", turn, R)[order])


@pytest.mark.parametrize("theta", [1.50, 1.545, 1.60, 1.65, 1.70])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_e_r_of_clouds_straddling_the_compact_threshold_is_the_dense_maximum(theta, seed):
    """The compact path (sign-aligned chords, pruned) is exact only while every quaternion is
    within pi/4 - 0.01 of the cloud's mean (rotation angle pi/2 - 0.02): past pi/4 two of them
    can have a negative dot, and the largest chord is then not the largest angle. Clouds of 40
    identities and 3 rotations by ``theta`` (so ~theta/2 from the mean in quaternion angle) on
    both sides: at 1.50, 1.545 every pair is within pi/2 and the cloud is compact; from 1.60 a
    pair has the dot cos(theta) < 0 (the largest chord, an angle 2 pi - 2 theta) while another is
    exactly a half turn apart (dot 0, e_R = pi). There e_R, from every kernel, must still be the
    largest angle over all pairs (bit for bit the dense maximum, pi to rounding), not the
    largest chord's angle (2.88 to 3.08 here) that the compact path would return."""
    from envs.core.metrics import _align

    rng = np.random.default_rng(seed)
    turn = Rotation.random(random_state=rng).as_matrix() if seed else np.eye(3)
    k = 40
    order = np.arange(k + 3) if seed == 0 else rng.permutation(k + 3)
    R = _straddling_cloud(theta, k, turn, order)
    n = len(R)
    q = quats(R)
    # the cloud's side of the threshold, from its quaternions' largest angle to their mean
    # (aligned to the first, as the compact test takes it)
    aligned = q * np.where(q @ q[0] >= 0, 1.0, -1.0)[:, None]
    c = aligned.sum(axis=0) / np.linalg.norm(aligned.sum(axis=0))
    spread = np.arccos(np.abs(aligned @ c).min())
    compact = theta < np.pi / 2 - 0.02
    assert (spread < np.pi / 4 - 0.01) == compact, spread
    if not compact:
        assert spread < np.pi / 4 + 0.09  # just past the threshold
    assert _align(q, np.empty((n, 4))) == compact  # the path this test means to take
    dense = _diameter_dense(q, True)
    if not compact:
        assert abs(dense - np.pi) <= 1e-12
    got = check_attitudes(R)  # _diameter == _diameter_dense bit for bit, == numpy within 1e-12
    p = rng.normal(size=(n, 3))
    off = np.zeros((n, 3))
    ep, eR = errors_env(p, R, off, np.empty((n, 4)), np.empty((n, 3)))
    assert eR == got == dense
    for chunks in (1, 2):
        assert errors_env_parallel(p, R, off, chunks) == (ep, eR)
    assert errors_env_small(p, R, off, errors_workspace(n)) == (ep, eR)
    assert sync_errors(p, R, off)[1] == eR


def test_few_bodies_e_r_is_the_dense_maximum_bit_for_bit_on_rounding_level_near_ties():
    """The few-bodies screen keeps the pairs whose ``|q_a . q_b|`` is within a margin of the
    smallest, because the dot and the evaluated angle (4 atan2(|q_a - s q_b|, |q_a + s q_b|)),
    each rounded, need not order near-tied pairs alike. Clouds of 32: two groups, about I and
    about a rotation by ``angle`` about y, each body turned by a jitter of ~1e-8 about an axis
    normal to y. That moves the quaternions by ~1e-8 (so all are distinct) but every cross pair's
    angle only at second order, ~1e-16: 256 pairs tied to within a few ulp, where the smallest
    dot often is not the pair of the largest angle (so a screen kept to the smallest dot alone
    misses it on several of these clouds). e_R from the few-bodies kernel must be the largest
    angle over all pairs bit for bit, as the pruned kernel's is."""
    clouds = 0
    for angle in (1.0, 2.0, 3.0, np.pi - 1e-3):
        pair = np.stack([np.eye(3), exp_so3(angle * np.array([0.0, 1.0, 0.0]))])
        for scale in (1e-8, 3e-8):
            for seed in range(30):
                rng = np.random.default_rng(seed)
                d = rng.normal(size=(32, 3))
                d[:, 1] = 0.0
                R = np.einsum("nab,nbc->nac", pair[np.arange(32) % 2], exp_so3(scale * d))
                q = quats(R)
                dense = _diameter_dense(q, True)
                assert abs(dense - angle) < 1e-12  # the ties are at the angle, to ~1e-16
                p = rng.normal(size=(32, 3))
                ref = errors_env(p, R, np.zeros((32, 3)), np.empty((32, 4)), np.empty((32, 3)))
                assert small_errors(p, R) == ref, (angle, scale, seed)
                assert ref[1] == _diameter(q, True) == dense
                clouds += 1
    assert clouds == 240


def test_many_random_clouds_both_errors():
    rng = np.random.default_rng(3)
    for trial in range(60):
        n = int(rng.integers(2, 120))
        z = rng.normal(size=(n, 3)) * rng.uniform(1e-6, 1e3) + rng.normal(size=3)
        check_positions(z)
        check_attitudes(random_rotations(rng, n, rng.uniform(0, np.pi)))


@pytest.mark.parametrize("eps", [1e-3, 1e-6, 1e-9])
def test_attitude_error_accurate_near_zero(eps):
    """Rotations about one axis with angles in [0, eps]: e_R is their range, to ~1e-9 relative."""
    rng = np.random.default_rng(4)
    axis = sphere(rng, 1)[0]
    ang = rng.uniform(0, eps, 80)
    ang[:2] = [0.0, eps]
    got = check_attitudes(exp_so3(ang[:, None] * axis))
    assert abs(got - eps) <= 1e-9 * eps


def test_attitude_error_accurate_near_pi():
    """Two attitudes a rotation of pi - d apart (about a generic axis), others close to them."""
    rng = np.random.default_rng(5)
    axis = sphere(rng, 1)[0]
    for d in (1e-3, 1e-7):
        R0 = exp_so3(0.2 * sphere(rng, 1)[0])
        R = [R0, R0 @ exp_so3((np.pi - d) * axis)]
        R += [R0 @ exp_so3(rng.uniform(0, 0.3) * axis) for _ in range(40)]
        got = check_attitudes(np.array(R))
        assert abs(got - (np.pi - d)) <= 1e-9


def test_sync_errors_over_batches_matches_dense():
    rng = np.random.default_rng(6)
    p = rng.normal(size=(4, 3, 50, 3))
    R = random_rotations(rng, 600, 2.0).reshape(4, 3, 50, 3, 3)
    off = rng.normal(size=(50, 3))
    ep, eR = sync_errors(p, R, off)
    ep_d, eR_d = sync_errors_dense(p, R, off)
    assert ep.shape == eR.shape == (4, 3)
    np.testing.assert_allclose(ep, ep_d, rtol=1e-12)
    np.testing.assert_allclose(eR, eR_d, rtol=1e-12, atol=1e-12)


def test_offsets_enter_the_position_error():
    """e_p is over z = p + d: bodies in formation (p_i = -d_i + c) have e_p = 0."""
    rng = np.random.default_rng(7)
    off = rng.normal(size=(40, 3))
    ep, _ = sync_errors(-off + [1.0, 2.0, 3.0], np.tile(np.eye(3), (40, 1, 1)), off)
    assert ep <= 1e-14


def test_is_synchronized_is_strict():
    assert is_synchronized(0.09, 0.04, 0.1, 0.05)
    assert not is_synchronized(0.1, 0.04, 0.1, 0.05)
    assert not is_synchronized(0.09, 0.05, 0.1, 0.05)


@pytest.mark.parametrize("turned", [False, True])
def test_e_r_of_cube_rotations_is_at_most_pi_and_the_same_on_every_kernel(turned):
    """The 24 rotations of the cube (optionally turned by one random rotation) hold pairs a half
    turn apart, whose quaternions are orthogonal (exactly, unturned): ``e_R`` never exceeds pi,
    is pi for the whole group, and the few-bodies and the full kernel agree bit for bit (the
    sign fold once gave pi on one and pi + 1 ulp on the other)."""
    from envs.core.batch import BatchSim
    from envs.scenarios import make_config

    G = Rotation.create_group("O").as_matrix()
    for seed in range(40):
        rng = np.random.default_rng(seed)
        n = 24 if seed == 0 else int(rng.integers(2, 25))
        base = Rotation.random(random_state=rng).as_matrix() if turned else np.eye(3)
        pick = np.arange(24) if seed == 0 else rng.integers(0, 24, n)
        R = np.einsum("ab,nbc->nac", base, G[pick])
        P = np.stack([np.arange(n) * 1.5, np.zeros(n), np.zeros(n)], axis=1)
        cfg = make_config("sync", n_agents=n, graph="ring")
        got = []
        for force_grid in (False, True):
            sim = BatchSim(cfg, 1, force_grid=force_grid, threads=1)
            sim.reset(positions=P, rotations=R)
            got.append(sim.e_R[0])
        assert got[0] == got[1] and got[0] <= np.pi, (seed, got)
        if seed == 0:
            assert got[0] == np.pi


def _shepperd_branches(R):
    """The quaternion of SPEC 7's points as Shepperd's method branches to it, in plain Python
    floats (the kernels' operations, one case taken)."""
    (R00, R01, R02), (R10, R11, R12), (R20, R21, R22) = (map(float, row) for row in R)
    tr = R00 + R11 + R22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [0.25 * s, (R21 - R12) / s, (R02 - R20) / s, (R10 - R01) / s]
    elif R00 > R11 and R00 > R22:
        s = 2.0 * math.sqrt(1.0 + R00 - R11 - R22)
        q = [(R21 - R12) / s, 0.25 * s, (R01 + R10) / s, (R02 + R20) / s]
    elif R11 > R22:
        s = 2.0 * math.sqrt(1.0 + R11 - R00 - R22)
        q = [(R02 - R20) / s, (R01 + R10) / s, 0.25 * s, (R12 + R21) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + R22 - R00 - R11)
        q = [(R10 - R01) / s, (R02 + R20) / s, (R12 + R21) / s, 0.25 * s]
    nrm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return [x / nrm for x in q]


def test_quaternions_selected_are_shepperds_branches_bit_for_bit():
    """quat_scalars selects Shepperd's case instead of branching to it: the same bits, on random
    rotations and on those at the cases' boundaries (trace 0, equal diagonal entries, half turns,
    quarter turns, the identity)."""
    from envs.core.metrics import _quats

    rng = np.random.default_rng(7)
    special = [np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]),
               np.diag([-1.0, -1.0, 1.0])]
    for axis in np.eye(3).tolist() + [[1, 1, 0], [1, 1, 1], [0, 1, 1], [1, 0, 1]]:
        for angle in (np.pi / 2, 2 * np.pi / 3, np.pi, -np.pi / 2):
            special.append(Rotation.from_rotvec(angle * np.array(axis) / np.linalg.norm(axis))
                           .as_matrix())
    R = np.concatenate([np.array(special), Rotation.random(5000, random_state=rng).as_matrix(),
                        exp_so3(rng.normal(size=(500, 3)) * 1e-9)])
    expected = np.array([_shepperd_branches(Ri) for Ri in R])
    got = np.empty_like(expected)
    _quats(np.ascontiguousarray(R), got)
    assert np.array_equal(got, expected)
    assert np.array_equal(quats(R), expected)
