"""SPEC 5.2: nonholonomic synchronization in two steps (positions, then attitudes; SA2/SA3).

Step 1 (positions): ``v_i = -k_p P_i a_i``, ``w_i = k_w cross(q_i, u_i / |u_i|)`` with
``a_i = R_i^T sum_j w_ij (z_i - z_j)``, ``u_i = -a_i``. Step 2 (attitudes): ``v_i = 0``,
``w_i = k_w sum_j w_ij sk(R_i^T R_j)``. Two switches from step 1 to step 2:

- ``nonholonomic`` (:class:`NonholonomicOracle`): the *global* position error, read from the env's
  ``infos``. Not a distributed controller: no body can measure ``e_p``.
- ``nonholonomic_local`` (:class:`NonholonomicLocal`): each body switches on what it observes.
"""
from __future__ import annotations

import numpy as np
from scipy.sparse.csgraph import shortest_path

from .base import (GainRange, Policy, attitude_term, consensus_term, local_disagreement, project,
                   require_no_reference, steering, twist)


class _TwoStep(Policy):
    """Shared step-1/step-2 laws; subclasses decide which bodies are in step 2."""

    def check_env(self) -> None:
        if not self.config.graph.is_symmetric:
            raise ValueError(
                f"{self.name}: SPEC 5.2 needs symmetric weights (SA2/SA3: an undirected, "
                f"connected graph); this env's graph is directed ({self.config.graph!r})")
        require_no_reference(self, "SPEC 5.2")

    def step2_mask(self, obs, infos, u) -> np.ndarray:
        """Boolean (..., n): which bodies apply step 2 (``u = -a``, (..., n, 3))."""
        raise NotImplementedError

    def twists(self, obs, infos=None):
        L, g = self.layout, self.gains
        u = consensus_term(L, obs)  # u_i = -a_i
        two = self.step2_mask(obs, infos, u)[..., None]
        v1 = g["k_p"] * project(self.action_model, u)
        w1 = g["k_w"] * steering(self.action_model, u)
        w2 = g["k_w"] * attitude_term(L, obs)
        return twist(np.where(two, 0.0, v1), np.where(two, w2, w1))


def global_position_error(infos, agents, lead_shape) -> np.ndarray:
    """The oracle's input, ``e_p`` broadcast to ``lead_shape + (n,)``.

    ``infos`` is a ParallelEnv's ``{agent: {"position_error": ...}}`` or, for batched
    observations, ``{"position_error": array broadcastable to lead_shape}``.
    """
    if infos is None:
        raise ValueError("nonholonomic: the oracle switch reads infos[agent]['position_error']; "
                         "pass the infos returned by the last reset() or step()")
    n = len(agents)
    if "position_error" in infos:
        e = np.asarray(infos["position_error"], dtype=float)
        if e.ndim == len(lead_shape):  # one error per env: the same for all its bodies
            e = e[..., None]
        return np.broadcast_to(e, lead_shape + (n,))
    try:
        e = np.array([infos[a]["position_error"] for a in agents], dtype=float)
    except KeyError as err:
        raise ValueError(f"nonholonomic: infos has no 'position_error' for {err}; expected "
                         "infos[agent]['position_error'] for every agent") from None
    return np.broadcast_to(e, lead_shape + (n,))


class NonholonomicOracle(_TwoStep):
    """SPEC 5.2 with the **oracle** switch: every body is in step 2 once the global position
    error ``e_p`` (``infos[agent]["position_error"]``) is below ``switch``.

    This is NOT a distributed controller: ``e_p`` is a max over all pairs that no body can
    observe; it is the upper reference the local switch is measured against. Step 2 freezes
    positions (``v = 0``), so the switch never flips back. ``switch`` (``None``: half the task's
    ``eps_p``) lies below ``eps_p`` so that positions stay synchronized through step 2.
    """

    name = "nonholonomic"

    @classmethod
    def default_gains(cls) -> dict:
        return {"k_p": 1.0, "k_w": 1.0, "switch": None}

    def step2_mask(self, obs, infos, u):
        thr = 0.5 * self.config.eps_p if self.gains["switch"] is None else self.gains["switch"]
        return global_position_error(infos, self.agents, obs.shape[:-2]) < thr


class LocalSwitch:
    """Per-body step-1 -> step-2 switch on the body's own observation (our rule; SPEC 5.2 and 5.5
    leave the local switch open).

    Body ``i`` sees, over its graph neighbours, ``e_i = max_j |R_i^T (z_j - z_i)|`` and
    ``m_i = |a_i| / sum_j w_ij``, its distance to their weighted mean. It enters step 2 after
    ``e_i <= switch_off`` and ``m_i < switch_on`` held for ``dwell >= 1`` consecutive calls, and
    returns to step 1 when ``e_i > switch_off`` (a neighbour still in step 1 may move). ``m_i``
    rather than ``e_i`` decides entry because a body whose neighbours are frozen at slightly
    different points stops at their mean with ``e_i > 0``: an entry rule on ``e_i`` alone
    deadlocks there.

    When every body is in step 2 nothing moves and every edge is at most ``switch_off``, so
    ``e_p <= diam(G) * switch_off``. Hence the defaults (``None``) are design constants from the
    task's ``eps_p`` and graph, not measurements: ``switch_on = 0.6 eps_p / diam(G)``,
    ``switch_off = 0.9 eps_p / diam(G)``, with :func:`graph_diameter`'s upper bound for
    ``diam(G)`` above 4,096 bodies (at most twice it: the thresholds smaller, the bound kept).
    ``switch_on = 0`` never switches. State: one flag and one counter per body (and batch
    entry), cleared by ``reset``.
    """

    GAINS = {"switch_on": None, "switch_off": None, "dwell": 10}
    RANGES = {"dwell": GainRange(low=1, integer=True, why="consecutive calls the entry "
                                 "condition holds")}

    def __init__(self, config, gains: dict):
        diam = graph_diameter(config.graph)
        self.on = 0.6 * config.eps_p / diam if gains["switch_on"] is None else gains["switch_on"]
        self.off = 0.9 * config.eps_p / diam if gains["switch_off"] is None \
            else gains["switch_off"]
        self.dwell = int(gains["dwell"])
        self.reset()

    def reset(self) -> None:
        self.step2 = None
        self.count = None

    def __call__(self, layout, obs, u) -> np.ndarray:
        """Boolean (..., n): which bodies apply step 2 now, given ``u = -a`` (..., n, 3).
        Advances the state by one call."""
        e = local_disagreement(layout, obs)
        deg = (layout.get(obs, "neighbours", "weight") * layout.get(obs, "neighbours", "mask"))
        m = np.linalg.norm(u, axis=-1) / np.maximum(deg[..., 0].sum(axis=-1), 1e-300)
        if self.step2 is None or self.step2.shape != e.shape:
            self.step2 = np.zeros(e.shape, dtype=bool)
            self.count = np.zeros(e.shape, dtype=np.int64)
        near = e <= self.off
        self.count = np.where(near & (m < self.on), self.count + 1, 0)
        self.step2 = np.where(self.step2, near, self.count >= self.dwell)
        return self.step2


#: graphs up to this many bodies get their exact diameter (a search from every body: ~1.7 s at
#: 4,096, ~10 s at 10,000); larger ones an upper bound from a few searches
EXACT_DIAMETER_BODIES = 4096


def graph_diameter(graph) -> int:
    """Largest hop distance between two bodies of ``graph`` (a design constant of
    :class:`LocalSwitch`), exact up to :data:`EXACT_DIAMETER_BODIES` bodies.

    Above, an upper bound ``2 ecc(c) >= diam(G)`` (``ecc``: a body's largest hop distance), the
    least over up to eight bodies ``c``, each the one nearest to every body searched from before
    (the ends of a double sweep, then each ``c`` and the body farthest from it): exact on lines
    and square grids of odd sides, at most twice the diameter (a ring). An upper bound keeps
    LocalSwitch's guarantee, its thresholds being the smaller for it."""
    # undirected hops: a graph passes as symmetric with weights apart by up to 1e-12, so a
    # one-way arc of 1e-13 may be in it (and 2 ecc(c) bounds the diameter of undirected graphs)
    adj = graph.weights_sparse > 0
    if graph.n <= EXACT_DIAMETER_BODIES:
        return max(1, int(shortest_path(adj, directed=False, unweighted=True).max()))

    def hops(s):
        return shortest_path(adj, directed=False, unweighted=True, indices=s)

    from_a = hops(int(np.argmax(hops(0))))
    far = np.maximum(from_a, hops(int(np.argmax(from_a))))
    lower, upper = int(from_a.max()), np.inf
    for _ in range(8):
        from_c = hops(int(np.argmin(far)))
        ecc = int(from_c.max())
        lower, upper = max(lower, ecc), min(upper, 2 * ecc)
        if upper <= lower:
            break
        far = np.maximum(far, np.maximum(from_c, hops(int(np.argmax(from_c)))))
    return max(1, int(upper))


class LocallySwitched:
    """Mixin for a policy whose bodies enter step 2 by a :class:`LocalSwitch` built from its gains
    (list it before the :class:`baselines.base.Policy` subclass)."""

    gain_ranges = {**Policy.gain_ranges, **LocalSwitch.RANGES}

    def __init__(self, env, **gains):
        super().__init__(env, **gains)
        self.switch = LocalSwitch(self.config, self.gains)

    def reset(self) -> None:
        if hasattr(self, "switch"):
            self.switch.reset()


class NonholonomicLocal(LocallySwitched, _TwoStep):
    """SPEC 5.2 with the local :class:`LocalSwitch`: a distributed controller (each body decides
    from its own observation only)."""

    name = "nonholonomic_local"

    @classmethod
    def default_gains(cls) -> dict:
        return {"k_p": 1.0, "k_w": 1.0, **LocalSwitch.GAINS}

    def step2_mask(self, obs, infos, u):
        return self.switch(self.layout, obs, u)
