"""The communication graph of envs.core.graph (SPEC 3)."""
from __future__ import annotations

import numpy as np
import pytest

from envs.core.graph import GAMMA_DENSE_MAX, GRAPH_NAMES, SEED_LAPLACIAN, Graph

SEEDS = [0, 1, 2, 3, 4]


def random_digraph(rng, n):
    """A strongly connected weighted digraph: a directed cycle plus random extra arcs."""
    W = np.zeros((n, n))
    perm = rng.permutation(n)
    W[perm, np.roll(perm, -1)] = rng.uniform(0.1, 3.0, n)
    extra = rng.random((n, n)) < 0.3
    W[extra] = rng.uniform(0.1, 3.0, extra.sum())
    np.fill_diagonal(W, 0.0)
    return W


def random_undirected(rng, n):
    W = random_digraph(rng, n)
    return np.maximum(W, W.T)


def test_seed_example_gamma():
    """SPEC 3: gamma ~ [0.36, 0.18, 0.73, 0.54]. By hand, L^T (2, 1, 4, 3) = 0 column by column
    (6*2 - 4*3, -1*2 + 2*1, -5*2 - 2*1 + 3*4, -3*4 + 4*3), so gamma = (2, 1, 4, 3)/sqrt(30)."""
    g = Graph.named("seed_example", 4)
    np.testing.assert_array_equal(g.laplacian, SEED_LAPLACIAN)
    gamma = g.gamma
    np.testing.assert_allclose(gamma, [0.36, 0.18, 0.73, 0.54], atol=0.01)
    np.testing.assert_allclose(gamma, np.array([2, 1, 4, 3]) / np.sqrt(30), rtol=0, atol=1e-14)
    np.testing.assert_allclose(g.laplacian.T @ gamma, 0.0, atol=1e-14)
    assert np.all(gamma > 0)
    assert abs(np.linalg.norm(gamma) - 1.0) < 1e-15
    assert not g.is_symmetric and not g.is_balanced and g.is_strongly_connected


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("n", [2, 3, 7, 20])
def test_gamma_of_random_digraph(seed, n):
    rng = np.random.default_rng(seed)
    g = Graph(random_digraph(rng, n))
    gamma = g.gamma
    L = g.laplacian
    np.testing.assert_allclose(L.T @ gamma, 0.0, atol=1e-12 * np.abs(L).max())
    assert np.all(gamma > 0)
    assert abs(np.linalg.norm(gamma) - 1.0) < 1e-14
    # L = D - W: rows sum to zero, off-diagonals are -W
    np.testing.assert_allclose(L.sum(axis=1), 0.0, atol=1e-13)
    np.testing.assert_array_equal(L - np.diag(np.diag(L)), -g.weights)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("n", [2, 5, 13])
def test_from_laplacian_round_trip(seed, n):
    rng = np.random.default_rng(seed)
    g = Graph(random_digraph(rng, n))
    g2 = Graph.from_laplacian(g.laplacian)
    assert g2 == g
    np.testing.assert_array_equal(g2.laplacian, g.laplacian)
    # pickling keeps the graph (vector envs ship configs to workers)
    import pickle
    assert pickle.loads(pickle.dumps(g)) == g


def _grid_degree(n, cols, i):
    r, c = divmod(i, cols)
    nbrs = [(r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)]
    return sum(0 <= cc < cols and rr >= 0 and rr * cols + cc < n for rr, cc in nbrs)


@pytest.mark.parametrize("n", [2, 3, 4, 5, 8, 9, 16, 17])
@pytest.mark.parametrize("name", [x for x in GRAPH_NAMES if x != "seed_example"])
def test_named_graphs(name, n):
    w = 0.7
    g = Graph.named(name, n, w)
    W = g.weights
    assert g.n == n and g.is_symmetric and g.is_balanced and g.is_strongly_connected
    np.testing.assert_array_equal(W, W.T)
    assert set(np.unique(W)) <= {0.0, w}
    deg = (W > 0).sum(axis=1)
    if name == "complete":
        expected = np.full(n, n - 1)
    elif name == "ring":
        expected = np.full(n, 2 if n > 2 else 1)
    elif name == "line":
        expected = np.array([1] + [2] * (n - 2) + [1]) if n > 2 else np.ones(n)
    elif name == "star":
        expected = np.array([n - 1] + [1] * (n - 1))
    else:  # grid, row-major on ceil(sqrt(n)) columns
        cols = int(np.ceil(np.sqrt(n)))
        expected = np.array([_grid_degree(n, cols, i) for i in range(n)])
    np.testing.assert_array_equal(deg, expected)
    assert g.max_degree == expected.max()
    # undirected connected: gamma is uniform
    np.testing.assert_allclose(g.gamma, np.full(n, 1 / np.sqrt(n)), rtol=0, atol=1e-14)
    if name == "line":
        np.testing.assert_array_equal(np.nonzero(W[0])[0], [1])
    if name == "ring" and n > 2:
        for i in range(n):
            assert set(np.nonzero(W[i])[0]) == {(i - 1) % n, (i + 1) % n}


def test_named_rejects_bad_arguments():
    with pytest.raises(KeyError, match="unknown name 'wheel'"):
        Graph.named("wheel", 4)
    with pytest.raises(ValueError, match="'seed_example' has 4 bodies, got n_agents = 5"):
        Graph.named("seed_example", 5)
    with pytest.raises(ValueError, match="at least 2 bodies"):
        Graph.named("ring", 1)
    for bad in (0.0, -1.0, np.nan, np.inf):
        with pytest.raises(ValueError, match="weight must be > 0"):
            Graph.named("ring", 4, bad)


@pytest.mark.parametrize(
    "weights, message",
    [
        ([[0, -1], [1, 0]], r"weights must be >= 0, got w\[0,1\] = -1"),
        ([[0, 1], [np.nan, 0]], r"weights must be finite, got w\[1,0\] = nan"),
        ([[0, np.inf], [1, 0]], r"weights must be finite, got w\[0,1\] = inf"),
        ([[0, 1, 1], [1, 0, 1]], r"n x n matrix, got shape \(2, 3\)"),
        (np.ones(4), r"n x n matrix, got shape \(4,\)"),
        ([[0, 1], [1, 2]], r"no self-loops, got w\[1,1\] = 2"),
        ([[0]], "at least 2 bodies"),
        # two undirected components {0, 1} and {2, 3}
        ([[0, 1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 1], [0, 0, 1, 0]],
         r"strongly connected \(SPEC 3, A2\); it has 2 strongly connected components"),
        # weakly but not strongly connected: 0 -> 1 only
        ([[0, 1], [0, 0]], "it has 2 strongly connected components"),
        # an isolated body
        ([[0, 1, 0], [1, 0, 0], [0, 0, 0]], "labels"),
    ],
)
def test_bad_weights_raise_clear_errors(weights, message):
    with pytest.raises(ValueError, match=message):
        Graph(weights)


@pytest.mark.parametrize(
    "L, message",
    [
        ([[1, 1], [-1, -1]], r"off-diagonal entries must be <= 0, got L\[0,1\] = 1"),
        ([[2, -1], [-1, 1]], "rows must sum to 0"),
        ([[1, -1, 0], [-1, 1, 0]], "must be square"),
        ([[np.nan, -1], [-1, 1]], r"must be finite, got L\[0,0\] = nan"),
        ([[1, -1], [0, 0]], "strongly connected"),
    ],
)
def test_bad_laplacian_raises(L, message):
    with pytest.raises(ValueError, match=message):
        Graph.from_laplacian(L)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("n", [2, 4, 9, 30])
def test_connected_symmetric_laplacian_is_psd_with_one_zero(seed, n):
    """SPEC 3 Fix: L is positive semidefinite, not definite; exactly one zero eigenvalue (along
    the ones vector) when connected. Tolerance 1e-10 relative to the spectral radius: eigvalsh is
    backward stable to ~n eps |L|, and the smallest nonzero eigenvalue (algebraic connectivity)
    of these graphs is >= 1e-3 |L|."""
    rng = np.random.default_rng(seed)
    g = Graph(random_undirected(rng, n))
    lam, vec = np.linalg.eigh(g.laplacian)
    tol = 1e-10 * lam.max()
    assert lam.min() > -tol
    assert (np.abs(lam) < tol).sum() == 1
    assert lam[1] > 1e-3 * lam.max()
    np.testing.assert_allclose(np.abs(vec[:, 0]), 1 / np.sqrt(n), atol=1e-8)
    # quadratic form x^T L x = 1/2 sum_ij w_ij (x_i - x_j)^2 >= 0
    x = rng.normal(size=n)
    W = g.weights
    np.testing.assert_allclose(x @ g.laplacian @ x,
                               0.5 * (W * (x[:, None] - x[None]) ** 2).sum(), rtol=1e-12)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("n", [2, 6, 25])
def test_csr_matches_weights(seed, n):
    rng = np.random.default_rng(seed)
    g = Graph(random_digraph(rng, n))
    indptr, indices, w = g.csr()
    assert indptr.dtype == np.int64 and indices.dtype == np.int64 and w.dtype == float
    assert indptr[0] == 0 and indptr[-1] == len(indices) == len(w) == (g.weights > 0).sum()
    dense = np.zeros((n, n))
    for i in range(n):
        cols = indices[indptr[i]:indptr[i + 1]]
        assert np.all(np.diff(cols) > 0)  # increasing j, no duplicates
        dense[i, cols] = w[indptr[i]:indptr[i + 1]]
    np.testing.assert_array_equal(dense, g.weights)


def test_weights_are_read_only_and_copied():
    W = np.array([[0.0, 1.0], [2.0, 0.0]])
    g = Graph(W)
    W[0, 1] = 5.0  # the caller's array is not shared
    assert g.weights[0, 1] == 1.0
    with pytest.raises(ValueError):
        g.weights[0, 1] = 3.0


# ---------------------------------------------------------------- sparse storage (issue 8)


def _dense_named(name, n, weight):
    """The dense construction the sparse builders replaced: a reference for them."""
    A = np.zeros((n, n))
    idx = np.arange(n)
    if name == "complete":
        A[:] = 1.0
    elif name == "ring":
        A[idx, (idx + 1) % n] = 1.0
    elif name == "line":
        A[idx[:-1], idx[1:]] = 1.0
    elif name == "star":
        A[0, 1:] = 1.0
    elif name == "grid":
        cols = int(np.ceil(np.sqrt(n)))
        right = idx[(idx % cols != cols - 1) & (idx + 1 < n)]
        A[right, right + 1] = 1.0
        down = idx[idx + cols < n]
        A[down, down + cols] = 1.0
    A = np.maximum(A, A.T)
    np.fill_diagonal(A, 0.0)
    return A * weight


@pytest.mark.parametrize("n", [2, 3, 5, 16, 17, 50])
@pytest.mark.parametrize("name", [x for x in GRAPH_NAMES if x != "seed_example"])
def test_sparse_named_graphs_equal_the_dense_construction(name, n):
    g = Graph.named(name, n, 0.7)
    ref = Graph(_dense_named(name, n, 0.7))
    assert g == ref and hash(g) == hash(ref)
    np.testing.assert_array_equal(g.weights, _dense_named(name, n, 0.7))
    np.testing.assert_array_equal(g.laplacian_sparse.toarray(), ref.laplacian)
    np.testing.assert_array_equal(g.weights_sparse.toarray(), ref.weights)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("n", [2, 3, 7, 40])
def test_sparse_gamma_equals_the_dense_null_vector(seed, n):
    """SPEC 3: the sparse LU solve of large graphs gives the SVD null vector to 1e-12."""
    from envs.core.graph import left_null_vector

    g = Graph(random_digraph(np.random.default_rng(seed), n))
    np.testing.assert_array_equal(g.laplacian_sparse.toarray(), g.laplacian)
    np.testing.assert_allclose(left_null_vector(g.laplacian_sparse), g.gamma, rtol=0, atol=1e-12)


def test_large_graphs_are_sparse_and_dense_views_are_bounded():
    from envs.core.graph import DENSE_MAX, GAMMA_DENSE_MAX, left_null_vector

    n = 100_000
    g = Graph.named("grid", n)  # would be 80 GB dense
    assert g.weights_sparse.nnz == g.num_edges < 4 * n and g.max_degree == 4
    indptr, indices, w = g.csr()
    assert indptr[-1] == indices.size == w.size == g.num_edges
    with pytest.raises(ValueError, match="dense views stop at"):
        g.weights
    with pytest.raises(ValueError, match="use laplacian_sparse"):
        g.laplacian
    gamma = g.gamma  # sparse solve: uniform for an undirected graph
    np.testing.assert_allclose(gamma, 1 / np.sqrt(n), rtol=1e-9)
    assert DENSE_MAX > GAMMA_DENSE_MAX
    # a directed graph above the dense-gamma size: L^T gamma = 0
    m = GAMMA_DENSE_MAX + 50
    d = Graph(random_digraph(np.random.default_rng(0), m))
    gd = d.gamma
    assert np.all(gd > 0)
    np.testing.assert_allclose(d.laplacian.T @ gd, 0.0, atol=1e-12 * np.abs(d.laplacian).max())
    np.testing.assert_allclose(left_null_vector(d.laplacian_sparse), gd, atol=0, rtol=0)


def test_bounds_on_bodies_and_weights():
    """issue 7 items 15, 16: explicit weights are bounded as graph_weight is; a complete graph
    and the number of bodies are bounded; complex weights are refused, not truncated."""
    from envs.core.graph import COMPLETE_MAX, MAX_BODIES, WEIGHT_LIMIT

    for big in (float(np.finfo(np.float32).max) * 2, 1e300, WEIGHT_LIMIT * 1.5):
        with pytest.raises(ValueError, match=r"weights must be <= 1e\+09 \(as graph_weight\)"):
            Graph([[0, big], [1, 0]])
    Graph([[0, WEIGHT_LIMIT], [1, 0]])  # the bound itself is allowed
    with pytest.raises(ValueError, match="weight must be > 0 and <= 1e"):
        Graph.named("ring", 4, 1e300)
    with pytest.raises(ValueError, match=f"'complete' is limited to {COMPLETE_MAX} bodies"):
        Graph.named("complete", COMPLETE_MAX + 1)
    with pytest.raises(ValueError, match=f"at most {MAX_BODIES} bodies"):
        Graph.named("ring", MAX_BODIES + 1)
    with pytest.raises(ValueError, match="real numbers"):
        Graph([[0, 1 + 1j], [1, 0]])
    with pytest.raises(ValueError, match="real numbers"):
        Graph({"a": 1})


def test_sparse_input_and_pickle():
    import pickle

    import scipy.sparse as sp

    W = random_digraph(np.random.default_rng(3), 9)
    g = Graph(sp.csr_matrix(W))
    assert g == Graph(W) and pickle.loads(pickle.dumps(g)) == g
    assert g.max_weight == W.max()


def test_a_sparse_matrix_is_checked_by_its_entries_duplicates_summed_zeros_dropped():
    """A scipy sparse matrix's entry is the sum of its stored duplicates, and a stored zero is
    no edge: Graph checks those entries (two halves of an over-large weight are refused, (2, -1)
    is the weight 1, a stored zero on the diagonal is no self-loop), and make_config takes the
    matrix as the dense one."""
    import scipy.sparse as sp

    from envs import make_config
    from envs.core.graph import WEIGHT_LIMIT

    ring = np.roll(np.eye(4), 1, 1) + np.roll(np.eye(4), -1, 1)
    c = sp.coo_matrix(ring)
    rows, cols = np.r_[c.row, 0], np.r_[c.col, 1]
    first = np.flatnonzero((c.row == 0) & (c.col == 1))[0]
    halves = np.r_[c.data, 0.6 * WEIGHT_LIMIT]
    halves[first] = 0.6 * WEIGHT_LIMIT
    with pytest.raises(ValueError, match=r"<= .*w\[0,1\] = 1200000000\.0"):
        Graph(sp.coo_matrix((halves, (rows, cols)), shape=(4, 4)))
    pair = np.r_[c.data, -1.0]
    pair[first] = 2.0
    assert Graph(sp.coo_matrix((pair, (rows, cols)), shape=(4, 4))) == Graph(ring)
    zero = sp.coo_matrix((np.r_[c.data, 0.0], (np.r_[c.row, 0], np.r_[c.col, 0])), shape=(4, 4))
    assert Graph(zero) == Graph(ring)
    assert make_config("sync", graph=sp.csr_matrix(ring)).graph == Graph(ring)
    with pytest.raises(ValueError, match="config field 'graph'.*self-loops"):
        make_config("sync", graph=sp.csr_matrix(ring + np.eye(4)))


def _grid_arcs(n):
    """Both arcs of every edge of the row-major grid on ceil(sqrt(n)) columns (as ``named``)."""
    cols = int(np.ceil(np.sqrt(n)))
    idx = np.arange(n)
    right = idx[(idx % cols != cols - 1) & (idx + 1 < n)]
    down = idx[idx + cols < n]
    src, dst = np.concatenate([right, down]), np.concatenate([right + 1, down + cols])
    return np.concatenate([src, dst]), np.concatenate([dst, src])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sparse_gamma_of_a_large_unbalanced_digraph_is_its_null_vector_to_rounding(seed):
    """SPEC 3 above the dense-gamma size, on a directed, unbalanced graph (so no shortcut: the
    sparse LU solve). ``W = diag(1/mu) S`` with ``S`` symmetric (a 100 x 100 grid, random
    weights) has ``gamma = mu / |mu|``: ``sum_i mu_i w_ij = sum_i s_ij = mu_j d_j``. With ``mu``
    spread over [1, 1000] the LU alone leaves a componentwise residual
    ``|L^T g|_j / (|L|^T g)_j`` of 6e-12 to 3e-11 on these seeds (and ``gamma`` 1e-11 to 6e-11
    off, relative); its iterative refinement brings them to at most 2e-14 and 3e-13. The bounds,
    5e-13 (~2000 eps) and 3e-12 (the rounding of ``S / mu`` moves gamma by ~cond eps), are >= 10x
    the refined values; the first is >= 12x below the LU alone's."""
    import scipy.sparse as sp

    from envs.core.graph import GAMMA_DENSE_MAX, left_null_vector

    n = 10_000
    rng = np.random.default_rng(seed)
    src, dst = _grid_arcs(n)
    half = src < dst
    s = rng.uniform(0.1, 3.0, half.sum())
    S = sp.csr_matrix((np.concatenate([s, s]),
                       (np.concatenate([src[half], dst[half]]),
                        np.concatenate([dst[half], src[half]]))), shape=(n, n))
    mu = rng.uniform(1.0, 1000.0, n)
    g = Graph(sp.diags(1.0 / mu) @ S)
    assert n > GAMMA_DENSE_MAX and not g.is_balanced and not g.is_symmetric
    gamma = g.gamma
    L = g.laplacian_sparse
    assert np.all(gamma > 0)
    assert abs(np.linalg.norm(gamma) - 1.0) < 1e-14
    residual = np.abs(L.T @ gamma)
    assert residual.max() <= 1e-12 * np.abs(L).max()
    assert np.all(residual <= 5e-13 * (abs(L).T @ gamma)), (residual / (abs(L).T @ gamma)).max()
    np.testing.assert_allclose(gamma, mu / np.linalg.norm(mu), rtol=3e-12, atol=0)
    np.testing.assert_array_equal(left_null_vector(L), gamma)


@pytest.mark.parametrize("scale", [1.0, 1e3])
@pytest.mark.parametrize("defect", [1e-6, 1e-3])
def test_a_laplacian_whose_rows_do_not_sum_to_zero_is_refused_not_rebuilt(scale, defect):
    """from_laplacian takes the off-diagonals as -W and rebuilds the diagonal as their sum: a
    matrix whose rows miss zero by more than rounding (1e-9 relative to its largest entry) is no
    Laplacian and must raise, naming what is wrong, not silently become another graph's. A row
    sum of rounding size (1e-13 relative) is still accepted, as the rebuilt Laplacian."""
    L = SEED_LAPLACIAN * scale
    for row in range(4):
        bad = L.copy()
        bad[row, row] += defect * np.abs(L).max()
        with pytest.raises(ValueError, match=r"Laplacian rows must sum to 0, got \["):
            Graph.from_laplacian(bad)
        off = L.copy()
        off[row, (row + 1) % 4] -= 0.5 * defect * np.abs(L).max()  # an off-diagonal made larger
        with pytest.raises(ValueError, match="Laplacian rows must sum to 0"):
            Graph.from_laplacian(off)
        close = L.copy()
        close[row, row] += 1e-13 * np.abs(L).max()
        assert Graph.from_laplacian(close) == Graph.named("seed_example", 4, scale)


def test_dense_gamma_resolves_entries_two_hundred_orders_of_magnitude_apart():
    """SPEC 3's gamma is positive; on a 200-body line whose weights are 10 one way and 1 the
    other, ``gamma_{i+1} / gamma_i = 1/10`` exactly (the flows balance along each edge), so its
    entries span 1e-199. The subtraction-free elimination gets every ratio to rounding; an SVD
    null vector had entries below ~1e-16 of the largest as noise (ratios off by 9.6x)."""
    n = 200
    W = np.zeros((n, n))
    i = np.arange(n - 1)
    W[i, i + 1] = 1.0
    W[i + 1, i] = 10.0
    for ratio, M in ((0.1, W), (10.0, W.T)):  # entries falling, then rising (no overflow)
        gamma = Graph(M).gamma
        assert np.all(gamma > 0) and abs(np.linalg.norm(gamma) - 1.0) < 1e-15
        np.testing.assert_allclose(gamma[1:] / gamma[:-1], ratio, rtol=1e-13)
        L = np.diag(M.sum(axis=1)) - M
        assert np.all(np.abs(L.T @ gamma) <= 1e-14 * (np.abs(L).T @ gamma))
    W[i, i + 1] = 1e-9  # and past float64: 10^18 an edge over 199 edges
    W[i + 1, i] = 1e9
    with pytest.raises(ValueError, match=r"gamma \(SPEC 3\) of this 200-body graph"):
        Graph(W).gamma


def _unequal_ring(n, rng, low=0.1, high=3.0):
    """A ring whose arcs both ways have independent weights uniform in [low, high] (sparse)."""
    import scipy.sparse as sp

    i = np.arange(n)
    j = (i + 1) % n
    return sp.coo_matrix((rng.uniform(low, high, 2 * n), (np.r_[i, j], np.r_[j, i])),
                         shape=(n, n))


def test_sparse_gamma_that_float64_does_not_resolve_is_refused_not_returned():
    """Above the dense size gamma is a sparse LU solve, whose error is relative to the largest
    entry: on a 5,000-body ring with random unequal weights both ways (entries spanning ~1e40)
    it came out with negative entries. It is refused, naming gamma, instead of returned."""
    g = Graph(_unequal_ring(5000, np.random.default_rng(0)))
    with pytest.raises(ValueError, match=r"gamma \(SPEC 3\) of this 5000-body graph is not "
                                         r"resolved"):
        g.gamma


def test_the_renderer_frames_a_graph_whose_gamma_is_refused_by_the_plain_mean():
    """gamma only frames the renderer's view: where it is refused (above), the view is framed
    on the bodies' plain mean instead of failing."""
    pytest.importorskip("matplotlib")
    from envs import make_config
    from envs.render import Renderer

    n = 5000
    rng = np.random.default_rng(0)
    cfg = make_config("sync", n_agents=n, graph=_unequal_ring(n, rng))
    p0 = rng.normal(size=(n, 3))
    r = Renderer(cfg, p0)
    assert np.array_equal(r._gamma, np.ones(n)) and np.isfinite(r.centre).all()
    r.close()


def test_a_nearly_balanced_graph_is_not_given_the_uniform_gamma():
    """``is_balanced`` (which gives the uniform gamma unchecked above the dense size) holds
    in-weights equal to out-weights to rounding, not to numpy's default 1e-5: a 2,000-body ring
    with one arc of weight 1 + 9e-6 is not balanced, and its gamma solves L^T gamma = 0."""
    n = 2000
    W = _unequal_ring(n, np.random.default_rng(0), 1.0, 1.0).tocsr()
    W[0, 1] = 1.0 + 9e-6
    g = Graph(W)
    assert n > GAMMA_DENSE_MAX and not g.is_balanced
    assert Graph(_unequal_ring(n, np.random.default_rng(0), 1.0, 1.0)).is_balanced
    L = g.laplacian_sparse
    gamma = g.gamma
    assert np.abs(L.T @ gamma).max() <= 1e-12 * np.abs(L).max()
    assert np.abs(L.T @ np.full(n, 1 / np.sqrt(n))).max() > 1e-7  # the uniform one does not
