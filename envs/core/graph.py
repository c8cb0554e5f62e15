"""The communication graph (SPEC 3).

``weights[i, j] = w_ij > 0`` iff body ``i`` receives body ``j``'s information (``j`` in ``N_i``).
``L = D - W`` with ``D = diag(sum_j w_ij)``; ``gamma`` is the positive, unit-norm left null vector.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import null_space
from scipy.sparse.csgraph import connected_components

GRAPH_NAMES = ("ring", "complete", "line", "star", "grid", "seed_example")

# SPEC 3: the seed's directed, strongly connected, unbalanced example.
SEED_LAPLACIAN = np.array(
    [[6.0, -1.0, -5.0, 0.0], [0.0, 2.0, -2.0, 0.0], [0.0, 0.0, 3.0, -3.0], [-4.0, 0.0, 0.0, 4.0]]
)


class Graph:
    """A fixed weighted digraph on ``n`` bodies, validated on construction.

    Raises ``ValueError`` for a non-square, non-finite or negative weight matrix, a self-loop, or
    a graph that is not strongly connected (SPEC 3, A2): no controller here can synchronize a
    disconnected group.
    """

    def __init__(self, weights, *, tol: float = 1e-12):
        W = np.array(weights, dtype=float)
        if W.ndim != 2 or W.shape[0] != W.shape[1]:
            raise ValueError(f"graph: weights must be an n x n matrix, got shape {W.shape}")
        if W.shape[0] < 2:
            raise ValueError(f"graph: need at least 2 bodies, got {W.shape[0]}")
        if not np.all(np.isfinite(W)):
            i, j = np.argwhere(~np.isfinite(W))[0]
            raise ValueError(f"graph: weights must be finite, got w[{i},{j}] = {W[i, j]}")
        if np.any(W < 0):
            i, j = np.argwhere(W < 0)[0]
            raise ValueError(f"graph: weights must be >= 0, got w[{i},{j}] = {W[i, j]}")
        if np.any(np.diag(W) != 0):
            i = int(np.flatnonzero(np.diag(W))[0])
            raise ValueError(f"graph: no self-loops, got w[{i},{i}] = {W[i, i]}")
        self._tol = tol
        self._W = W
        self._W.setflags(write=False)
        if not self.is_strongly_connected:
            n_comp, labels = connected_components(W > 0, directed=True, connection="strong")
            raise ValueError(
                f"graph: must be strongly connected (SPEC 3, A2); it has {n_comp} strongly "
                f"connected components, labels {labels.tolist()}"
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
        """Undirected ``ring``, ``complete``, ``line``, ``star`` (hub 0), ``grid`` (row-major on
        ``ceil(sqrt(n))`` columns), or the directed ``seed_example`` (n = 4, SPEC 3)."""
        if name not in GRAPH_NAMES:
            raise KeyError(f"graph: unknown name {name!r}; expected one of {GRAPH_NAMES}")
        if name == "seed_example":
            if n != 4:
                raise ValueError(f"graph: 'seed_example' has 4 bodies, got n_agents = {n}")
            return cls.from_laplacian(SEED_LAPLACIAN * weight)
        if n < 2:
            raise ValueError(f"graph: need at least 2 bodies, got n_agents = {n}")
        if not (np.isfinite(weight) and weight > 0):
            raise ValueError(f"graph: weight must be > 0, got {weight}")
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
        return cls(A * weight)

    # ------------------------------------------------------------------ properties
    @property
    def n(self) -> int:
        return self._W.shape[0]

    @property
    def weights(self) -> np.ndarray:
        """``W`` (read-only view)."""
        return self._W

    @property
    def laplacian(self) -> np.ndarray:
        """``L = D - W`` (SPEC 3)."""
        return np.diag(self._W.sum(axis=1)) - self._W

    @property
    def gamma(self) -> np.ndarray:
        """Positive unit-norm left null vector: ``L.T @ gamma = 0`` (SPEC 3)."""
        ns = null_space(self.laplacian.T)
        g = ns[:, 0]
        g = g * np.sign(g[np.argmax(np.abs(g))])
        return g / np.linalg.norm(g)

    @property
    def is_symmetric(self) -> bool:
        """Symmetric weights, i.e. an undirected graph (SPEC 3, SA2/SA3)."""
        return bool(np.allclose(self._W, self._W.T, atol=self._tol, rtol=0.0))

    @property
    def is_strongly_connected(self) -> bool:
        n_comp, _ = connected_components(self._W > 0, directed=True, connection="strong")
        return n_comp == 1

    @property
    def is_balanced(self) -> bool:
        """In-weight equals out-weight at every node (``1^T L = 0``)."""
        return bool(np.allclose(self._W.sum(axis=0), self._W.sum(axis=1), atol=1e-9))

    @property
    def max_degree(self) -> int:
        """Largest number of neighbours any body receives from."""
        return int((self._W > 0).sum(axis=1).max())

    def csr(self):
        """Neighbour lists as CSR arrays ``(indptr, indices, weights)`` in increasing ``j``."""
        mask = self._W > 0
        counts = mask.sum(axis=1)
        indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        rows, cols = np.nonzero(mask)
        return indptr, cols.astype(np.int64), self._W[rows, cols].astype(float)

    def __eq__(self, other) -> bool:
        return isinstance(other, Graph) and np.array_equal(self._W, other._W)

    def __hash__(self):
        return hash(self._W.tobytes())

    def __repr__(self) -> str:
        kind = "undirected" if self.is_symmetric else "directed"
        return f"Graph(n={self.n}, {kind}, edges={int((self._W > 0).sum())})"

    def __reduce__(self):
        return (Graph, (np.array(self._W),))
