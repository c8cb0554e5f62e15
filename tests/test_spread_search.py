"""The spread-cloud e_R search (envs/core/spread_search.py): its float32 screen, its k-d order
and the caps that let it skip pairs, and the search itself, which equals the every-pair one bit
for bit on clouds built to stress it."""
import numpy as np
import pytest
from numba import njit
from scipy.spatial.transform import Rotation

from envs.core.metrics import errors_env, errors_env_parallel
from envs.core.spread_search import (
    _ORDER_MIN,
    _SCREEN32,
    _SUB,
    _cap_bound,
    _caps,
    _order,
    _order_threads,
    _screen8,
    _seed,
    _spread_angle,
    _spread_angle_all,
    _spread_rows,
    _spread_value,
    _tile,
)


def test_float32_screen_flags_every_row_with_a_near_orthogonal_column():
    """_screen8 (the spread search's float32 screen) sets bit r iff row a + r has a column in
    [b0, b1) with |dot| <= T, up to float32 rounding (< 1e-6, far inside _SCREEN32 = 4e-6):
    on partial tiles, and on the last block, whose rows past n - 1 repeat row n - 1."""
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
    within the cap (unit centre, chord radius) of its run of 8, of its tile and (in the k-d
    order) of its run of _SUB, which is what the search's skip bound assumes; below _ORDER_MIN
    the order is the index order and no tile is ever skipped (infinite radii, blocks' and
    tiles'; no sub-tile caps). The threads' build (_order_threads) gives
    the same arrays."""
    _order_on_threads = njit(parallel=True)(lambda q, qt, c: _order_threads(q, qt, c))

    rng = np.random.default_rng(5)
    for n in (1000, _ORDER_MIN + 13):
        q = rng.normal(size=(n, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        qt = np.empty((4, n))
        perm, xt, bc, br, tc, tr, sc, sr = _order(q, qt)
        assert np.array_equal(np.sort(perm), np.arange(n))
        assert np.array_equal(xt, q[perm].T)
        for chunks in (2, 3):  # the threads' build: the same order and caps, bit for bit
            qt2 = np.empty((4, n))
            assert all(np.array_equal(u, v) for u, v in
                       zip(_order_on_threads(q, qt2, chunks),
                           (perm, xt, bc, br, tc, tr, sc, sr)))
            assert np.array_equal(qt2.view(np.float32)[:, :n], qt.view(np.float32)[:, :n])
        cols = qt.view(np.float32)[:, :n]
        assert np.array_equal(cols, q[perm].T.astype(np.float32))
        x = q[perm]
        runs = ((8, bc, br), (_tile(n), tc, tr)) + (((_SUB, sc, sr),) if n >= _ORDER_MIN else ())
        for size, cen, rad in runs:
            assert np.allclose(np.linalg.norm(cen, axis=1), 1.0, atol=1e-15)
            g = np.arange(n) // size
            assert np.all(np.linalg.norm(x - cen[g], axis=1) <= rad[g])
        if n < _ORDER_MIN:
            assert np.array_equal(perm, np.arange(n)) and np.all(np.isinf(tr))
            assert np.all(np.isinf(br)) and sr.shape == (0,)  # no sub-tile is skipped
        else:
            # compact (else nothing is skipped): caps half as wide as the index order's
            _, unordered = _caps(np.ascontiguousarray(q), _tile(n))
            assert np.all(np.isfinite(tr)) and np.median(tr) < 0.5 * np.median(unordered)


def test_cap_bound_is_below_every_dot_product_of_its_block_and_tile():
    """_cap_bound (the spread search's skip test) <= min |x . y| over the block's and the tile's
    (or the sub-tile's) attitudes, on sampled pairs of a k-d ordered cloud; and it is not
    vacuous: it rules out some pairs."""
    rng = np.random.default_rng(9)
    n = max(_ORDER_MIN + 100, 40_000)  # caps small enough to rule pairs out
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    perm, _, bc, br, tc, tr, sc, sr = _order(q, np.empty((4, n)))
    x = q[perm]
    for size, cen, rad in ((_tile(n), tc, tr), (_SUB, sc, sr)):
        useful = 0
        for _ in range(3000):
            kb = int(rng.integers(0, len(bc)))
            g = int(rng.integers(0, len(cen)))
            low = _cap_bound(bc, br, kb, cen, rad, g)
            true = np.abs(x[8 * kb:8 * kb + 8] @ x[g * size:(g + 1) * size].T).min()
            assert low <= true + 1e-12, (size, kb, g, low, true)
            useful += low > 1e-3
        assert useful > 300


def test_sub_tile_skips_change_nothing_but_the_pairs_screened():
    """The k-d order's sub-tile caps (runs of _SUB columns) only skip pairs: _spread_rows with
    them and without (empty sub-tile caps: every unskipped tile screened whole) finds the same
    smallest |dot| and records the same pairs within _EVAL of it, on a spread cloud where some
    (block, sub-tile) inside unskipped (block, tile) pairs are ruled out, so the skips happen."""
    from envs.core.pair_distance import _EVAL

    rng = np.random.default_rng(33)
    n = _ORDER_MIN + 517  # a partial last tile and sub-tile
    q = Rotation.random(n, random_state=rng).as_quat()[:, [3, 0, 1, 2]]
    q[q[:, 0] < 0] *= -1.0
    qt = np.empty((4, n))
    order = _order(q, qt)
    perm, xt, bc, br, tc, tr, sc, sr = order
    seed = _seed(xt, qt)
    coarse = (perm, xt, bc, br, tc, tr, np.zeros((0, 4)), np.empty(0))
    found = []
    for o in (order, coarse):
        ca, cb = np.empty(n, np.int64), np.empty(n, np.int64)
        best, nc = _spread_rows(q, qt, o, seed, np.int64(0), np.int64(1), ca, cb)
        assert nc >= 0
        d = np.abs(np.einsum("ij,ij->i", q[ca[:nc]], q[cb[:nc]]))
        keep = d <= best + _EVAL
        found.append((best, sorted(zip(np.minimum(ca[:nc], cb[:nc])[keep],
                                       np.maximum(ca[:nc], cb[:nc])[keep]))))
    assert found[0][0] == found[1][0] and found[0][1] == found[1][1] and found[0][1]
    # the sub-tile skips are not vacuous here: blocks meet tiles they cannot skip whole but
    # some of whose runs of _SUB columns they can
    T = found[0][0] + 2.0 * _EVAL + _SCREEN32
    tile = _tile(n)
    kb = np.arange(len(bc))
    g = np.arange(len(tc))
    tb = np.abs(bc @ tc.T) - br[:, None] - tr[None, :] - br[:, None] * tr[None, :]
    sbnd = np.abs(bc @ sc.T) - br[:, None] - sr[None, :] - br[:, None] * sr[None, :]
    kept_tile = tb[:, (np.arange(len(sc)) * _SUB) // tile] <= T
    upper = (np.arange(len(sc))[None, :] + 1) * _SUB > 8 * kb[:, None]
    assert len(g) > 1 and np.count_nonzero(kept_tile & upper & (sbnd > T)) > 100


def test_spread_search_on_a_nan_attitude_finishes():
    """A NaN attitude (the core reached directly, past the env's checks) that starts a block or
    a sub-tile gives NaN cap bounds, which the search must neither skip on nor loop on:
    _spread_angle on an ordered spread cloud with NaN rows (one in 97, so that some start a
    block) returns, in a subprocess with a time limit (a loop there would otherwise hang the
    suite; the sub-tile runs' first version did loop here)."""
    import subprocess
    import sys

    code = (
        "import numpy as np\n"
        "from envs.core.spread_search import _ORDER_MIN, _spread_angle\n"
        "rng = np.random.default_rng(4)\n"
        "n = _ORDER_MIN + 300\n"
        "q = rng.normal(size=(n, 4)); q /= np.linalg.norm(q, axis=1, keepdims=True)\n"
        "q[::97] = np.nan\n"
        "v = _spread_angle(q, np.empty((4, n)), np.empty(n, np.int64), np.empty(n, np.int64))\n"
        "print(type(v).__name__)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=240, cwd=str(__import__("pathlib").Path(__file__).parents[1]))
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "float"
