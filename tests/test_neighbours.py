"""Fixed-radius neighbour search (envs/core/neighbours.py): the cell grid finds exactly what
checking all pairs finds, for clouds that stress it (clustered, spread past 2^20 cells an axis,
planar, cell boundaries, duplicates, sizes around the grid threshold)."""
import math

import numpy as np
import pytest

from envs.core.neighbours import GRID_MIN_BODIES, neighbour_lists, neighbours_within


def brute(p, radius):
    """Every ``j != i`` with ``sum_k (p_jk - p_ik)^2 < radius^2``, by index, with that squared
    distance summed in the same order (so it matches the kernels bit for bit)."""
    out = []
    r2 = radius * radius
    for i in range(len(p)):
        js, ds = [], []
        for j in range(len(p)):
            dx, dy, dz = (float(p[j, k]) - float(p[i, k]) for k in range(3))
            d2 = dx * dx + dy * dy + dz * dz
            if j != i and d2 < r2:
                js.append(j)
                ds.append(d2)
        out.append((np.array(js, dtype=np.int64), np.array(ds)))
    return out


def same_as_sets(lists, ref):
    for i, ((j, d2), (jr, dr)) in enumerate(zip(lists, ref)):
        order = np.argsort(j, kind="stable")
        assert np.array_equal(j[order], jr), f"body {i}"
        assert np.array_equal(d2[order], dr), f"body {i}: squared distances differ"


def clouds():
    rng = np.random.default_rng(0)
    yield "uniform dense", rng.uniform(-2, 2, (300, 3)), 0.7
    yield "uniform sparse", rng.uniform(-50, 50, (200, 3)), 3.0
    centres = rng.uniform(-20, 20, (5, 3))
    yield "clustered", (centres[rng.integers(0, 5, 400)] + rng.normal(0, 0.3, (400, 3))), 0.5
    planar = rng.uniform(-5, 5, (250, 3))
    planar[:, 2] = 0.0
    yield "planar", planar, 1.0
    line = np.zeros((120, 3))
    line[:, 0] = np.linspace(-3, 3, 120)
    yield "collinear", line, 0.2
    # coordinates on multiples of half the radius: half the bodies sit on cell boundaries, and
    # many pairs are exactly one radius apart (excluded: the test is strict)
    lattice = np.stack(np.meshgrid(*[np.arange(7) * 0.25] * 3, indexing="ij"), -1).reshape(-1, 3)
    yield "lattice on cell boundaries", lattice - 1.0, 0.5
    dup = rng.uniform(-1, 1, (60, 3))
    dup[30:] = dup[:30]  # coincident pairs: distance 0, still neighbours
    yield "duplicates", dup, 0.4
    yield "negative and large offsets", rng.uniform(-1, 1, (100, 3)) + [-1e5, 3e4, -7.0], 0.6


@pytest.mark.parametrize("name,p,radius", list(clouds()), ids=[c[0] for c in clouds()])
def test_grid_finds_the_same_neighbours_as_all_pairs(name, p, radius):
    ref = brute(p, radius)
    lists, used = neighbour_lists(p, radius, force_grid=True)
    assert used, "the grid should handle this cloud"
    same_as_sets(lists, ref)
    assert any(len(j) for j, _ in ref) or name == "uniform sparse"


@pytest.mark.parametrize("sweep", [True, False], ids=["sweep (as the step)", "one-off queries"])
def test_grid_lists_candidates_by_cell_then_index(sweep):
    """The documented order (consumers' sums depend on it): cells lexicographically, then index."""
    rng = np.random.default_rng(1)
    p = rng.uniform(-3, 3, (200, 3))
    radius = 0.9
    lists, used = neighbour_lists(p, radius, force_grid=True, sweep=sweep)
    assert used
    cell = np.floor(p / radius).astype(np.int64)
    for j, _ in lists:
        keys = [tuple(cell[x]) + (int(x),) for x in j]
        assert keys == sorted(keys)


def test_all_pairs_path_lists_candidates_by_index():
    rng = np.random.default_rng(2)
    p = rng.uniform(-1, 1, (30, 3))
    lists, used = neighbour_lists(p, 0.8)
    assert not used
    for (j, d2), (jr, dr) in zip(lists, brute(p, 0.8)):
        assert np.array_equal(j, jr) and np.array_equal(d2, dr)


@pytest.mark.parametrize("name, spread, radius", [
    ("two clusters 1e7 apart", 1e7, 1.0),  # 1e7 cells of edge 1 along x, past 2^20
    ("a radius far below the spacing", 0.0, 1e-7),  # 2e7 cells of edge 1e-7 on every axis
    ("1e300 apart", 1e300, 0.5),
])
def test_bodies_spread_past_the_key_range_get_wider_cells_and_the_same_neighbours(
        name, spread, radius):
    """Past 2^20 cells an axis the cells widen (to the extent / (2^20 - 2)) instead of the
    search falling back to all pairs (15 s a step at 100,000 bodies): the same neighbours."""
    from envs.core.neighbours import build_grid

    rng = np.random.default_rng(3)
    p = rng.uniform(-1, 1, (80, 3))
    p[:40, 0] += spread
    p[41] = p[40] + radius * 0.5  # a pair within even the tiny radius
    p[43] = p[42] + [radius * 0.999, 0.0, 0.0]
    lists, used = neighbour_lists(p, radius, force_grid=True)
    assert used and (build_grid(p, radius)[3] <= (1 << 20) + 2).all()
    ref = brute(p, radius)
    same_as_sets(lists, ref)
    assert 41 in ref[40][0] and 43 in ref[42][0]


@pytest.mark.parametrize("bad", [np.nan, np.inf, 1.7e308], ids=["nan", "inf", "1.7e308"])
def test_coordinates_without_a_keyable_cell_fall_back_to_all_pairs(bad):
    """A coordinate that is not finite, or an extent that overflows (1.7e308 - (-1.7e308)): no
    cell keys, all pairs."""
    rng = np.random.default_rng(6)
    p = rng.uniform(-1, 1, (60, 3))
    p[7, 1] = bad
    p[8, 1] = -bad
    lists, used = neighbour_lists(p, 0.5)
    assert not used
    same_as_sets(lists, brute(p, 0.5))


@pytest.mark.parametrize("n", [GRID_MIN_BODIES - 1, GRID_MIN_BODIES, GRID_MIN_BODIES + 1])
@pytest.mark.parametrize("force_grid", [False, True])
def test_threshold_and_force_grid_choose_the_path_not_the_answer(n, force_grid):
    rng = np.random.default_rng(n)
    p = rng.uniform(-1.5, 1.5, (n, 3))
    lists, used = neighbour_lists(p, 0.8, force_grid=force_grid)
    assert used == (force_grid or n >= GRID_MIN_BODIES)
    same_as_sets(lists, brute(p, 0.8))


def test_sweep_and_one_off_queries_agree_exactly():
    rng = np.random.default_rng(4)
    p = np.concatenate([rng.normal(0, 0.5, (150, 3)), rng.uniform(-6, 6, (150, 3))])
    a, _ = neighbour_lists(p, 0.6, force_grid=True, sweep=True)
    b, _ = neighbour_lists(p, 0.6, force_grid=True, sweep=False)
    for (ja, da), (jb, db) in zip(a, b):
        assert np.array_equal(ja, jb) and np.array_equal(da, db)


def test_neighbours_within_is_sorted_and_symmetric():
    rng = np.random.default_rng(5)
    p = rng.uniform(-2, 2, (120, 3))
    nb = neighbours_within(p, 0.7)
    for i, js in enumerate(nb):
        assert np.all(np.diff(js) > 0)
        for j in js:
            assert i in nb[j]
            assert math.dist(p[i], p[j]) < 0.7 + 1e-12


def test_single_body_has_no_neighbours():
    lists, _ = neighbour_lists(np.zeros((1, 3)), 1.0, force_grid=True)
    assert len(lists) == 1 and len(lists[0][0]) == 0


def test_radix_argsort_is_a_stable_argsort():
    from envs.core.neighbours import radix_argsort

    rng = np.random.default_rng(0)
    for keys in (rng.integers(0, 5, 300), rng.integers(0, 2**62, 500), np.zeros(7, np.int64),
                 np.arange(40)[::-1].copy(), np.array([], np.int64), np.array([3])):
        keys = keys.astype(np.int64)
        assert np.array_equal(radix_argsort(keys), np.argsort(keys, kind="stable"))


@pytest.mark.parametrize("n", [2, 30, 300])
def test_closest_pair_is_the_all_pairs_minimum(n):
    """The grid-based closest pair (reset validation, no n x n matrix) equals the dense argmin,
    ties broken as np.argmin breaks them."""
    from envs.core.neighbours import closest_pair

    rng = np.random.default_rng(n)
    p = rng.uniform(-3, 3, (n, 3))
    p[n // 2] = p[0]  # a duplicate: distance 0
    d2 = ((p[:, None] - p[None]) ** 2).sum(-1)
    d2[np.arange(n), np.arange(n)] = np.inf
    for radius in (0.5, 100.0):
        i, j, best = closest_pair(p, radius)
        ri, rj = np.unravel_index(np.argmin(d2), d2.shape)
        assert (i, j) == (ri, rj) and best == 0.0
    p[n // 2] += 10.0
    p[0] -= 10.0
    i, j, best = closest_pair(p, 1e-3)
    assert (i, j, best) == (-1, -1, np.inf) or best < 1e-6
