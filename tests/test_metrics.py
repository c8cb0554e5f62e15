"""SPEC 7 errors (envs/core/metrics.py): the pruned diameter kernels return the exact maxima over
all pairs, on clouds built to defeat the pruning, and e_R stays accurate near 0 and near pi."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from envs.core.metrics import (
    SMALL_BODIES,
    _diameter,
    _diameter_dense,
    _quat,
    errors_env,
    errors_env_parallel,
    errors_env_small,
    errors_env_small_ws,
    errors_workspace,
    is_synchronized,
    sync_errors,
    sync_errors_dense,
)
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


def test_float32_screen_flags_every_row_with_a_near_orthogonal_column():
    """_screen8 (the spread search's float32 screen) sets bit r iff row a + r has a column in
    [b0, b1) with |dot| <= T, up to float32 rounding (< 1e-6, far inside _SCREEN32 = 4e-6):
    on partial tiles, and on the last block, whose rows past n - 1 repeat row n - 1."""
    from envs.core.metrics import _SCREEN32, _screen8

    rng = np.random.default_rng(11)
    n = 600
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    # plant near-orthogonal pairs: row 40 + r against column 300 + 5 r, |dot| = 10^-(r + 3)
    for r in range(8):
        a, b = 40 + r, 300 + 5 * r
        q[b] -= (q[b] @ q[a]) * q[a]
        q[b] /= np.linalg.norm(q[b])
        q[b] = q[b] + 10.0 ** -(r + 3) * q[a]
        q[b] /= np.linalg.norm(q[b])
    y = np.ascontiguousarray(q.T.astype(np.float32))
    checked = 0
    for a, b0, b1 in [(40, 290, 345), (40, 0, n), (36, 256, 512), (n - 3, 0, n), (592, 7, 19),
                      *((int(rng.integers(0, n - 1)), int(rng.integers(0, n // 2)),
                         int(rng.integers(n // 2, n + 1))) for _ in range(40))]:
        rows = np.minimum(a + np.arange(8), n - 1)
        dots = np.abs(q[rows] @ q[b0:b1].T).min(axis=1)
        for T in (1e-7, 1e-5, 1e-3, 0.05):
            bits = _screen8(y[0], y[1], y[2], y[3], a, n, b0, b1, np.float32(T))
            for r in range(8):
                if dots[r] <= T - 1e-6:
                    assert bits >> r & 1, (a, b0, b1, r, T, dots[r])
                    checked += 1
                elif dots[r] > T + 1e-6:
                    assert not bits >> r & 1, (a, b0, b1, r, T, dots[r])
                    checked += 1
    assert checked > 1000
    assert _SCREEN32 >= 4 * 1e-6


@pytest.mark.parametrize("n", [700, 2100, 12_001])
def test_spread_search_is_the_exhaustive_one_bit_for_bit(n):
    """_spread_angle (float32 screen of 8-row blocks against tiles of columns, then exact rows;
    from _ORDER_MIN attitudes in a k-d tree's order, with (block, tile) pairs skipped by their
    caps) == _spread_angle_all (every pair in float64, no screen), on spread clouds with planted
    near-orthogonal pairs, near-ties within _EVAL among them, across blocks, tiles and the last
    partial block and tile; and on two threads' and three threads' blocks."""
    from envs.core.metrics import (
        _ORDER_MIN,
        _spread_angle,
        _spread_angle_all,
        errors_env,
        errors_env_parallel,
    )

    assert (n >= _ORDER_MIN) == (n > 10_000)  # the largest case takes the ordered path
    rng = np.random.default_rng(n)
    for trial in range(4):
        q = rng.normal(size=(n, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        # the smallest pair's row: last of a block, the last block, first of a block, any
        first = (8 * int(rng.integers(0, n // 8 - 1)) + 7, n - 2, 8 * int(rng.integers(0, n // 8)),
                 int(rng.integers(0, n - 1)))[trial]
        for k, eps in enumerate((3e-9, 3e-9 + 2e-11, 3e-9 + 5e-10, 1e-8)):
            a = first if k == 0 else int(rng.integers(0, n - 1))
            b = int(rng.integers(a + 1, n))
            q[b] -= (q[b] @ q[a]) * q[a]
            q[b] = q[b] / np.linalg.norm(q[b]) + eps * q[a]
            q[b] /= np.linalg.norm(q[b])
        q *= np.where(rng.random(n) < 0.5, -1.0, 1.0)[:, None]
        ref = _spread_angle_all(q)
        assert ref > np.pi - 1e-7
        got = _spread_angle(q, np.empty((4, n)), np.empty(n, np.int64), np.empty(n, np.int64))
        assert got == ref
        R = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
        p = np.zeros((n, 3))
        full = errors_env(p, R, p, np.empty((n, 4)), np.empty((n, 3)))
        for chunks in (2, 3):
            assert errors_env_parallel(p, R, p, chunks) == full


def tie_heavy_clouds(rng, n):
    """Attitude clouds with many pairs near the smallest ``|dot|``: along a great circle (met in
    the order, the running minimum would fall at almost every tile), two clusters a half-turn
    apart (many products within the float32 margin), and two points repeated (every cross pair
    ties exactly)."""
    th = rng.uniform(0, 2 * np.pi, n)
    circle = np.stack([np.cos(th), np.sin(th), 1e-3 * rng.normal(size=n),
                       1e-3 * rng.normal(size=n)], axis=1)
    centres = np.linalg.qr(rng.normal(size=(4, 2)))[0].T  # two orthonormal quaternions
    clusters = centres[rng.integers(0, 2, n)] + 0.05 * rng.normal(size=(n, 4))
    ties = centres[rng.integers(0, 2, n)]
    for name, q in (("great circle", circle), ("two clusters", clusters), ("exact ties", ties)):
        yield name, q / np.linalg.norm(q, axis=1, keepdims=True)


def test_spread_search_on_tie_heavy_clouds_is_the_exhaustive_one_bit_for_bit():
    """On clouds with many near-ties, in the k-d order (n >= _ORDER_MIN): _spread_angle ==
    _spread_angle_all; with a candidate buffer of 4 the rows' search drops the candidates the
    running minimum left behind (_prune_candidates) and keeps the exact answer, and gives up (-1,
    the caller then checks every pair) only when the ties alone fill the buffer."""
    from envs.core.metrics import (
        _ORDER_MIN,
        _order,
        _seed,
        _spread_angle,
        _spread_angle_all,
        _spread_rows,
        _spread_value,
    )

    rng = np.random.default_rng(21)
    n = _ORDER_MIN + 808
    for name, q in tie_heavy_clouds(rng, n):
        ref = _spread_angle_all(q)
        assert ref > np.pi - 0.1, name
        scratch = np.empty((4, n)), np.empty(n, np.int64), np.empty(n, np.int64)
        assert _spread_angle(q, *scratch) == ref, name
        qt = np.empty((4, n))
        ca, cb = np.empty(4, np.int64), np.empty(4, np.int64)
        order = _order(q, qt)
        best, nc = _spread_rows(q, qt, order, _seed(order[1], qt), np.int64(0), np.int64(1), ca,
                                cb)
        if name == "exact ties":
            assert nc == -1
        else:
            assert 0 < nc <= 2, (name, nc)
            assert _spread_value(q, best, ca, cb, np.int64(nc)) == ref, name


def test_spread_search_order_is_a_permutation_whose_caps_hold_their_runs():
    """_order: perm is a permutation, the float32 columns are q[perm], and every attitude lies
    within the cap (unit centre, chord radius) of its run of 8 and of its tile, which is what the
    search's skip bound assumes; below _ORDER_MIN the order is the index order and no tile is
    ever skipped (infinite radii). The threads' build (_order_threads) gives the same arrays."""
    from numba import njit

    from envs.core.metrics import _ORDER_MIN, _caps, _order, _order_threads, _tile

    _order_on_threads = njit(parallel=True)(lambda q, qt, c: _order_threads(q, qt, c))

    rng = np.random.default_rng(5)
    for n in (1000, _ORDER_MIN + 13):
        q = rng.normal(size=(n, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        qt = np.empty((4, n))
        perm, xt, bc, br, tc, tr = _order(q, qt)
        assert np.array_equal(np.sort(perm), np.arange(n))
        assert np.array_equal(xt, q[perm].T)
        for chunks in (2, 3):  # the threads' build: the same order and caps, bit for bit
            qt2 = np.empty((4, n))
            assert all(np.array_equal(u, v) for u, v in
                       zip(_order_on_threads(q, qt2, chunks), (perm, xt, bc, br, tc, tr)))
            assert np.array_equal(qt2.view(np.float32)[:, :n], qt.view(np.float32)[:, :n])
        cols = qt.view(np.float32)[:, :n]
        assert np.array_equal(cols, q[perm].T.astype(np.float32))
        x = q[perm]
        for size, cen, rad in ((8, bc, br), (_tile(n), tc, tr)):
            assert np.allclose(np.linalg.norm(cen, axis=1), 1.0, atol=1e-15)
            g = np.arange(n) // size
            assert np.all(np.linalg.norm(x - cen[g], axis=1) <= rad[g])
        if n < _ORDER_MIN:
            assert np.array_equal(perm, np.arange(n)) and np.all(np.isinf(tr))
        else:
            # compact (else nothing is skipped): caps half as wide as the index order's
            _, unordered = _caps(np.ascontiguousarray(q), _tile(n))
            assert np.all(np.isfinite(tr)) and np.median(tr) < 0.5 * np.median(unordered)


def test_cap_bound_is_below_every_dot_product_of_its_block_and_tile():
    """_cap_bound (the spread search's skip test) <= min |x . y| over the block's and the tile's
    attitudes, on sampled (block, tile) pairs of a k-d ordered cloud; and it is not vacuous:
    it rules out some pairs."""
    from envs.core.metrics import _ORDER_MIN, _cap_bound, _order, _tile

    rng = np.random.default_rng(9)
    n = max(_ORDER_MIN + 100, 40_000)  # caps small enough to rule pairs out
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    perm, _, bc, br, tc, tr = _order(q, np.empty((4, n)))
    x = q[perm]
    tile = _tile(n)
    useful = 0
    for _ in range(3000):
        kb = int(rng.integers(0, len(bc)))
        g = int(rng.integers(0, len(tc)))
        low = _cap_bound(bc, br, kb, tc, tr, g)
        true = np.abs(x[8 * kb:8 * kb + 8] @ x[g * tile:(g + 1) * tile].T).min()
        assert low <= true + 1e-12, (kb, g, low, true)
        useful += low > 1e-3
    assert useful > 300
