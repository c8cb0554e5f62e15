"""The communication graph (SPEC 3), held as a sparse matrix.

``weights[i, j] = w_ij > 0`` iff body ``i`` receives body ``j``'s information (``j`` in ``N_i``).
``L = D - W`` with ``D = diag(sum_j w_ij)``; ``gamma`` is the positive, unit-norm left null vector.
Named graphs are built as CSR directly (``ring`` on 100,000 bodies holds 200,000 weights, not
10^10); dense views are given on request up to :data:`DENSE_MAX` bodies.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import splu

from .initial import WORLD_LIMIT

GRAPH_NAMES = ("ring", "complete", "line", "star", "grid", "seed_example")

# SPEC 3: the seed's directed, strongly connected, unbalanced example.
SEED_LAPLACIAN = np.array(
    [[6.0, -1.0, -5.0, 0.0], [0.0, 2.0, -2.0, 0.0], [0.0, 0.0, 3.0, -3.0], [-4.0, 0.0, 0.0, 4.0]]
)

#: largest weight accepted, as for ``graph_weight``: keeps observations (float32) and V_i finite
WEIGHT_LIMIT = WORLD_LIMIT
#: most bodies of any graph (a bound on memory: the step holds ~1 kB a body)
MAX_BODIES = 1_000_000
#: most bodies of a ``complete`` graph: n (n - 1) weights, and observations 14 (n - 1) wide
COMPLETE_MAX = 1000
#: most bodies for which dense ``weights`` / ``laplacian`` views are built (8 n^2 bytes each)
DENSE_MAX = 4096
#: up to this many bodies ``gamma`` comes from a dense subtraction-free elimination
#: (:func:`gth_left_null_vector`, O(n^3): 0.65 s at 1,024 bodies), above it from a sparse LU solve
GAMMA_DENSE_MAX = 1024
#: largest ``|L^T gamma|_j / (|L|^T gamma)_j`` the sparse solve's ``gamma`` may have (~2e-14 where
#: it resolves the graph; a result that fails some equation by more is refused, not returned)
GAMMA_RESIDUAL = 1e-8


def gth_left_null_vector(W: np.ndarray) -> np.ndarray:
    """Positive unit-norm ``gamma`` with ``L^T gamma = 0``, ``L = D - W`` (SPEC 3), for the
    dense weights ``W`` of a strongly connected graph: ``-L`` is the generator of a Markov chain
    with rates ``w_ij`` from ``i`` to ``j``, ``gamma`` its stationary vector, found by the
    Grassmann-Taksar-Heyman elimination. It subtracts nothing, so every entry has a small
    relative error and comes out positive, however many orders of magnitude the entries span
    (an SVD null vector has an absolute error, which turns entries below ~1e-16 of the largest
    to noise, of either sign). scipy has no such routine; O(n^3). ``ValueError`` where the
    entries span more than float64 holds (the smallest would underflow to 0)."""
    A = np.array(W, dtype=float)
    np.fill_diagonal(A, 0.0)
    A /= A.max()  # gamma does not change with the scale of W; this keeps the ratios below
    n = A.shape[0]
    for k in range(n - 1, 0, -1):
        s = A[k, :k].sum()  # the rate out of k into the states left: > 0 when connected
        A[:k, k] /= s
        A[:k, :k] += np.outer(A[:k, k], A[k, :k])
    x = np.empty(n)
    x[0] = 1.0
    for k in range(1, n):
        x[k] = x[:k] @ A[:k, k]
        if x[k] > 1e150:  # rescale before the entries (and the norm's squares) overflow
            x[:k + 1] /= x[k]
    if not (np.isfinite(A).all() and np.isfinite(x).all()):
        raise ValueError(f"graph: gamma (SPEC 3) of this {n}-body graph overflows float64 "
                         "(its weights' ratios along paths exceed 1e308)")
    x /= x.max()
    if x.min() <= 0.0:
        raise ValueError(f"graph: gamma (SPEC 3) of this {n}-body graph has entries below "
                         "float64's range relative to its largest (their ratio exceeds 1e308)")
    return x / np.linalg.norm(x)


def left_null_vector(L) -> np.ndarray:
    """Positive unit-norm ``gamma`` with ``L^T gamma = 0`` for the sparse Laplacian ``L`` of a
    strongly connected graph (SPEC 3): the kernel is one-dimensional, so replacing the last
    equation of ``L^T g = 0`` by ``sum g = 1`` gives a nonsingular system, solved by sparse LU.
    ``ValueError`` where the result does not resolve every entry (:data:`GAMMA_RESIDUAL`)."""
    n = L.shape[0]
    T = sp.coo_matrix(sp.csr_matrix(L).T)
    keep = T.row != n - 1
    rows = np.concatenate([T.row[keep], np.full(n, n - 1)])
    cols = np.concatenate([T.col[keep], np.arange(n)])
    A = sp.csc_matrix((np.concatenate([T.data[keep], np.ones(n)]), (rows, cols)), shape=(n, n))
    b = np.zeros(n)
    b[n - 1] = 1.0
    lu = splu(A, permc_spec="MMD_AT_PLUS_A")  # far less fill-in than COLAMD on grids
    g = lu.solve(b)
    for _ in range(3):  # iterative refinement: the LU of a large grid loses ~1e-8 alone
        g -= lu.solve(A @ g - b)
    # the solve's error is relative to the largest entry: entries many orders of magnitude below
    # it (a long chain of unequal weights both ways) come out as noise, of either sign. Each
    # equation (L^T g)_j = 0 is checked against the size of its terms: that catches noise, but
    # bounds no entry's error (an accepted 1,200-body ring of such weights had entries 4e-4 off)
    worst = np.inf
    if np.all(np.isfinite(g)) and g.min() > 0.0:
        worst = float((np.abs(T @ g) / (abs(T) @ g)).max())  # T = L^T
    if not worst <= GAMMA_RESIDUAL:
        raise ValueError(
            f"graph: gamma (SPEC 3) of this {n}-body graph is not resolved by the sparse solve "
            f"(smallest entry {g.min() / np.abs(g).max():.3g} of the largest, largest relative "
            f"residual {worst:.3g}; expected entries > 0 and residuals <= {GAMMA_RESIDUAL:g}): "
            "its entries span more orders of magnitude than float64 resolves this way; graphs "
            f"of at most {GAMMA_DENSE_MAX} bodies use an exact elimination")
    return g / np.linalg.norm(g)


def _canonical(S, n):
    S = sp.csr_matrix(S, shape=(n, n), dtype=float)
    S.sum_duplicates()
    S.eliminate_zeros()
    S.sort_indices()
    S.indptr = S.indptr.astype(np.int64)
    S.indices = S.indices.astype(np.int64)
    return S


def plain_weights(S):
    """JSON-friendly weights of an n x n scipy sparse matrix (duplicates summed): the dense
    nested list up to :data:`DENSE_MAX` bodies, else ``{"n": n, "rows": [...], "cols": [...],
    "weights": [...]}`` (the nonzero ``w_ij``)."""
    n = S.shape[0]
    S = _canonical(sp.csr_matrix(S, dtype=float, copy=True), n)  # the caller's stays as it is
    if n <= DENSE_MAX:
        return S.toarray().tolist()
    C = S.tocoo()
    return {"n": int(n), "rows": C.row.tolist(), "cols": C.col.tolist(),
            "weights": C.data.tolist()}


class Graph:
    """A fixed weighted digraph on ``n`` bodies, validated on construction.

    ``weights`` is an n x n array-like or a scipy sparse matrix. Raises ``ValueError`` for a
    non-square, non-real, non-finite, negative or too large (> :data:`WEIGHT_LIMIT`) weight, a
    self-loop, more than :data:`MAX_BODIES` bodies, or a graph that is not strongly connected
    (SPEC 3, A2): no controller here can synchronize a disconnected group.
    """

    def __init__(self, weights, *, tol: float = 1e-12):
        if sp.issparse(weights):
            if weights.ndim != 2 or weights.shape[0] != weights.shape[1]:
                raise ValueError(f"graph: weights must be an n x n matrix, got shape "
                                 f"{weights.shape}")
            if weights.dtype.kind not in "fiub":
                raise ValueError(f"graph: weights must be real numbers, got dtype "
                                 f"{weights.dtype}")
            n = weights.shape[0]
            # the matrix's entries, checked as such: duplicates summed, stored zeros dropped
            S = sp.coo_matrix(weights).astype(float)
            S.sum_duplicates()
            S.eliminate_zeros()
            rows, cols, vals = S.row, S.col, S.data
        else:
            try:
                W = np.asarray(weights)
            except (TypeError, ValueError):
                W = None
            if W is None or W.dtype.kind not in "fiub":
                raise ValueError(f"graph: weights must be an n x n matrix of real numbers, got "
                                 f"{type(weights).__name__} {weights!r:.80}")
            W = W.astype(float)
            if W.ndim != 2 or W.shape[0] != W.shape[1]:
                raise ValueError(f"graph: weights must be an n x n matrix, got shape {W.shape}")
            n = W.shape[0]
            rows, cols = np.nonzero(W != 0)  # NaN != 0: kept, and refused below
            vals = W[rows, cols]
        if n < 2:
            raise ValueError(f"graph: need at least 2 bodies, got {n}")
        if n > MAX_BODIES:
            raise ValueError(f"graph: at most {MAX_BODIES} bodies, got {n}")
        bad = np.flatnonzero(~np.isfinite(vals))
        if bad.size:
            k = bad[0]
            raise ValueError(f"graph: weights must be finite, got w[{rows[k]},{cols[k]}] = "
                             f"{vals[k]}")
        bad = np.flatnonzero(vals > WEIGHT_LIMIT)
        if bad.size:
            k = bad[0]
            raise ValueError(f"graph: weights must be <= {WEIGHT_LIMIT:g} (as graph_weight), got "
                             f"w[{rows[k]},{cols[k]}] = {vals[k]}")
        bad = np.flatnonzero(vals < 0)
        if bad.size:
            k = bad[0]
            raise ValueError(f"graph: weights must be >= 0, got w[{rows[k]},{cols[k]}] = "
                             f"{vals[k]}")
        loops = np.flatnonzero(rows == cols)
        if loops.size:
            k = loops[0]
            raise ValueError(f"graph: no self-loops, got w[{rows[k]},{rows[k]}] = {vals[k]}")
        self._tol = tol
        self._S = _canonical(sp.coo_matrix((vals, (rows, cols)), shape=(n, n)), n)
        self._dense = None
        n_comp, labels = connected_components(self._S, directed=True, connection="strong")
        if n_comp != 1:
            shown = labels.tolist() if n <= 64 else f"{labels[:64].tolist()} ..."
            raise ValueError(
                f"graph: must be strongly connected (SPEC 3, A2); it has {n_comp} strongly "
                f"connected components, labels {shown}"
            )

    # ------------------------------------------------------------------ builders
    @classmethod
    def from_laplacian(cls, L) -> "Graph":
        """The graph whose weighted Laplacian ``D - W`` is ``L`` (rows must sum to 0)."""
        L = np.array(L, dtype=float)
        if L.ndim != 2 or L.shape[0] != L.shape[1]:
            raise ValueError(f"graph: Laplacian must be square, got shape {L.shape}")
        if not np.all(np.isfinite(L)):
            i, j = np.argwhere(~np.isfinite(L))[0]
            raise ValueError(f"graph: Laplacian entries must be finite, got L[{i},{j}] = {L[i, j]}")
        off = L - np.diag(np.diag(L))
        if np.any(off > 0):
            i, j = np.argwhere(off > 0)[0]
            raise ValueError(f"graph: a Laplacian's off-diagonal entries must be <= 0, got "
                             f"L[{i},{j}] = {L[i, j]}")
        if not np.allclose(L.sum(axis=1), 0.0, atol=1e-9 * max(1.0, np.abs(L).max())):
            raise ValueError(f"graph: Laplacian rows must sum to 0, got {L.sum(axis=1)}")
        return cls(-off)

    @classmethod
    def named(cls, name: str, n: int, weight: float = 1.0) -> "Graph":
        """Undirected ``ring``, ``complete`` (up to :data:`COMPLETE_MAX` bodies), ``line``,
        ``star`` (hub 0), ``grid`` (row-major on ``ceil(sqrt(n))`` columns), or the directed
        ``seed_example`` (n = 4, SPEC 3); built as sparse arcs, never as a dense matrix."""
        if name not in GRAPH_NAMES:
            raise KeyError(f"graph: unknown name {name!r}; expected one of {GRAPH_NAMES}")
        if name == "seed_example":
            if n != 4:
                raise ValueError(f"graph: 'seed_example' has 4 bodies, got n_agents = {n}")
            return cls.from_laplacian(SEED_LAPLACIAN * weight)
        if n < 2:
            raise ValueError(f"graph: need at least 2 bodies, got n_agents = {n}")
        if n > MAX_BODIES:
            raise ValueError(f"graph: at most {MAX_BODIES} bodies, got n_agents = {n}")
        if name == "complete" and n > COMPLETE_MAX:
            raise ValueError(f"graph: 'complete' is limited to {COMPLETE_MAX} bodies (n (n - 1) "
                             f"weights, observations 14 (n - 1) wide), got n_agents = {n}; use "
                             "'grid', 'ring' or 'line'")
        if not (np.isfinite(weight) and 0 < weight <= WEIGHT_LIMIT):
            raise ValueError(f"graph: weight must be > 0 and <= {WEIGHT_LIMIT:g}, got {weight}")
        idx = np.arange(n)
        if name == "complete":
            src, dst = np.repeat(idx, n), np.tile(idx, n)
        elif name == "ring":
            src, dst = idx, (idx + 1) % n
        elif name == "line":
            src, dst = idx[:-1], idx[1:]
        elif name == "star":
            src, dst = np.zeros(n - 1, np.int64), idx[1:]
        else:  # grid
            cols = int(np.ceil(np.sqrt(n)))
            right = idx[(idx % cols != cols - 1) & (idx + 1 < n)]
            down = idx[idx + cols < n]
            src, dst = np.concatenate([right, down]), np.concatenate([right + 1, down + cols])
        keep = src != dst
        src, dst = src[keep], dst[keep]
        # symmetrize (the arcs both ways, duplicates merged to one weight)
        rows, cols = np.concatenate([src, dst]), np.concatenate([dst, src])
        A = sp.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(n, n))
        A.data[:] = weight
        return cls(A)

    # ------------------------------------------------------------------ properties
    @property
    def n(self) -> int:
        return self._S.shape[0]

    @property
    def weights_sparse(self):
        """``W`` as a scipy CSR matrix (a copy; sorted indices, no explicit zeros)."""
        return self._S.copy()

    @property
    def laplacian_sparse(self):
        """``L = D - W`` as a scipy CSR matrix (SPEC 3)."""
        return _canonical(sp.diags(self._degrees()) - self._S, self.n)

    def _degrees(self) -> np.ndarray:
        """``sum_j w_ij``, one summation order for the dense and the sparse ``L``."""
        return np.asarray(self._S.sum(axis=1)).ravel()

    def _check_dense(self, what):
        if self.n > DENSE_MAX:
            raise ValueError(f"graph: a dense {what} of {self.n} bodies needs {8 * self.n**2:.3g} "
                             f"bytes; dense views stop at {DENSE_MAX} bodies (use "
                             f"{what}_sparse)")

    @property
    def weights(self) -> np.ndarray:
        """``W`` as a dense read-only array (up to :data:`DENSE_MAX` bodies)."""
        if self._dense is None:
            self._check_dense("weights")
            W = self._S.toarray()
            W.setflags(write=False)
            self._dense = W
        return self._dense

    @property
    def laplacian(self) -> np.ndarray:
        """``L = D - W`` (SPEC 3), dense (up to :data:`DENSE_MAX` bodies)."""
        self._check_dense("laplacian")
        return np.diag(self._degrees()) - self.weights

    @property
    def gamma(self) -> np.ndarray:
        """Positive unit-norm left null vector: ``L.T @ gamma = 0`` (SPEC 3)."""
        if self.n > GAMMA_DENSE_MAX:
            if self.is_balanced:  # 1^T L = 0 exactly
                return np.full(self.n, 1.0 / np.sqrt(self.n))
            return left_null_vector(self.laplacian_sparse)
        return gth_left_null_vector(self.weights)

    @property
    def is_symmetric(self) -> bool:
        """Symmetric weights, i.e. an undirected graph (SPEC 3, SA2/SA3)."""
        D = self._S - self._S.T
        return bool(D.nnz == 0 or np.abs(D.data).max() <= self._tol)

    @property
    def is_strongly_connected(self) -> bool:
        return True  # checked on construction

    @property
    def is_balanced(self) -> bool:
        """In-weight equals out-weight at every node (``1^T L = 0``)."""
        S = self._S
        # rtol 1e-12, not numpy's 1e-5: a uniform gamma is given for balanced graphs unchecked
        return bool(np.allclose(np.asarray(S.sum(axis=0)).ravel(),
                                np.asarray(S.sum(axis=1)).ravel(), rtol=1e-12, atol=1e-9))

    @property
    def max_degree(self) -> int:
        """Largest number of neighbours any body receives from."""
        return int(np.diff(self._S.indptr).max())

    @property
    def max_weight(self) -> float:
        """Largest weight (the bound of the ``weight`` observation field)."""
        return float(self._S.data.max())

    @property
    def num_edges(self) -> int:
        """Number of arcs ``(i, j)`` with ``w_ij > 0``."""
        return int(self._S.nnz)

    def to_plain(self):
        """JSON-friendly weights (:func:`plain_weights`)."""
        return plain_weights(self._S)

    def csr(self):
        """Neighbour lists as CSR arrays ``(indptr, indices, weights)`` in increasing ``j``."""
        S = self._S
        return S.indptr.copy(), S.indices.copy(), S.data.copy()

    def __eq__(self, other) -> bool:
        if not isinstance(other, Graph) or other.n != self.n:
            return False
        a, b = self._S, other._S
        return (np.array_equal(a.indptr, b.indptr) and np.array_equal(a.indices, b.indices)
                and np.array_equal(a.data, b.data))

    def __hash__(self):
        S = self._S
        return hash((self.n, S.indptr.tobytes(), S.indices.tobytes(), S.data.tobytes()))

    def __repr__(self) -> str:
        kind = "undirected" if self.is_symmetric else "directed"
        return f"Graph(n={self.n}, {kind}, edges={self.num_edges})"

    def __reduce__(self):
        return (Graph, (self._S.copy(),))
