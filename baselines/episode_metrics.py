"""SPEC 7 metrics of one episode, and their aggregates over episodes.

An :class:`EpisodeRecorder` samples an env after ``reset`` and after every ``step`` into an
:class:`EpisodeSeries` (time ``t_k = k dt``, ``k = 0..T``); :func:`summarize` turns a series into
one row of per-episode metrics and :func:`aggregate` rows into a summary. The pure functions
(:func:`time_to_sync`, :func:`first_sync`, :func:`effort_per_step`, :func:`constraint_violation`,
:func:`body_clearance`, :func:`obstacle_clearance`) take plain arrays, so hand-made trajectories
test them.

Choices where SPEC 7 is silent (stated once, here):

- *Synchronized* at ``t_k``: ``e_p < eps_p and e_R < eps_R`` (the env's ``infos``). *Time to sync*:
  the first ``t_k`` from which every later sample is synchronized; NaN when the last one is not.
  *First time synchronized*: the first synchronized sample; *fraction after first*: the share of
  samples from then on that are synchronized (1 for a policy that stays). *Success*: synchronized
  at the end of the episode and no collision (the env stops at the first
  collision, so a colliding episode never reaches the horizon).
- *Collisions* count the colliding pairs (body-body, ``|p_i - p_j| <= r``, only when the config's
  ``collisions`` is on) and body-obstacle pairs (``|p_i - o_k| <= rho_k + r``, always) summed over
  the samples, recomputed from the poses (SPEC 4) because the env's ``infos`` give only a total.
- *Clearance* ``min(d) - r`` over what counts as a collision, recomputed exactly from the poses
  (the env's ``min_clearance`` is capped at ``sensing_radius - r``); NaN when nothing counts
  (no obstacles and body collisions off, as in plain rendezvous).
- *Effort* ``sum_t sum_i (|v_i|^2 + |w_i|^2) dt`` over all bodies (the twist is held over a step,
  so the sum is the exact integral); ``effort_per_body`` divides by ``n``;
  ``effort_after_first_sync`` is the part spent from the first synchronized sample on.
- *Constraint violation* ``max_t,i,l |q_i^l . v_i|``; the planar variant adds ``|w_x|, |w_y|``
  (rotation about z only, SPEC 4).
- ``V_c`` is the env's ``potential`` (each ``U`` capped at ``u_cap``, SPEC 6), clamped at 0: it
  is a sum of non-negative terms, and the kernel's float sum can land a few ulps below zero.
- Row values are rounded to 12 significant digits (``7.05``, not ``7.050000000000001``): no metric
  means more, and the CSV then reads back exactly, so a resumed run aggregates the same numbers.
"""
from __future__ import annotations

import dataclasses
import io
import math
import warnings
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from envs.core.potentials import obstacle_distance_blocks

from .output import write_atomic

NAN = float("nan")


# ---------------------------------------------------------------------- pure functions
def time_to_sync(e_p, e_R, eps_p: float, eps_R: float, dt: float) -> float:
    """First time ``t_k = k dt`` from which ``e_p < eps_p and e_R < eps_R`` holds to the end
    (SPEC 7); NaN if the last sample is not synchronized."""
    sync = (np.asarray(e_p) < eps_p) & (np.asarray(e_R) < eps_R)
    if sync.size == 0 or not sync[-1]:
        return NAN
    bad = np.flatnonzero(~sync)
    k = 0 if bad.size == 0 else int(bad[-1]) + 1
    return k * float(dt)


def first_sync(e_p, e_R, eps_p: float, eps_R: float, dt: float) -> tuple:
    """``(first time t_k synchronized, fraction of the samples from then on that are)``
    (SPEC 7); NaN for both if never synchronized. A policy that reaches the thresholds early and
    then hovers across them has an early first time, a late :func:`time_to_sync` and a fraction
    below 1."""
    sync = (np.asarray(e_p) < eps_p) & (np.asarray(e_R) < eps_R)
    hits = np.flatnonzero(sync)
    if hits.size == 0:
        return NAN, NAN
    k = int(hits[0])
    return k * float(dt), float(sync[k:].mean())


def effort_per_step(twists, dt: float) -> np.ndarray:
    """``sum_i (|v_i|^2 + |w_i|^2) dt`` for each step of twists (T, n, 6) (SPEC 7)."""
    tw = np.asarray(twists, dtype=float)
    return (tw**2).sum(axis=(-2, -1)) * float(dt)


def constraint_violation(twists, forbidden, planar: bool = False) -> np.ndarray:
    """``max_i,l |q_i^l . v_i|`` per step for twists (T, n, 6) and the action model's ``forbidden``
    (n, 3, 2), zero-padded columns (SPEC 4); planar adds ``|w_x|, |w_y|``."""
    tw = np.asarray(twists, dtype=float)
    qv = np.abs(np.einsum("nkl,...nk->...nl", np.asarray(forbidden, dtype=float), tw[..., :3]))
    out = qv.max(axis=(-2, -1), initial=0.0)
    if planar:
        out = np.maximum(out, np.abs(tw[..., 3:5]).max(axis=(-2, -1), initial=0.0))
    return out


def body_clearance(p, r: float) -> tuple:
    """``(min_{i<j} |p_i - p_j| - r, number of pairs with |p_i - p_j| <= r)`` for p (n, 3)
    (SPEC 7's clearance, SPEC 4's collision)."""
    p = np.asarray(p, dtype=float)
    if p.shape[0] < 2:
        return math.inf, 0
    tree = cKDTree(p)
    d, _ = tree.query(p, k=2)
    # counted, not listed (query_pairs' set held every pair of a rendezvous, all within r):
    # ordered pairs with d <= r, each body with itself included
    return float(d[:, 1].min()) - r, (int(tree.count_neighbors(tree, r)) - p.shape[0]) // 2


def obstacle_clearance(p, obstacles, r: float) -> tuple:
    """``(min_{i,k} |p_i - o_k| - rho_k - r, number of pairs with |p_i - o_k| - rho_k <= r)`` for
    p (n, 3) and obstacle rows ``(x, y, z, rho)`` (SPEC 4)."""
    obstacles = np.asarray(obstacles, dtype=float).reshape(-1, 4)
    if obstacles.shape[0] == 0:
        return math.inf, 0
    low, hits = math.inf, 0
    for _, ds in obstacle_distance_blocks(p, obstacles[:, :3], obstacles[:, 3], _BLOCK):
        low, hits = min(low, float(ds.min(initial=math.inf))), hits + int((ds <= r).sum())
    return low - r, hits


#: body-obstacle distances :func:`obstacle_clearance` computes at a time (``None``: the default
#: of :func:`envs.core.potentials.obstacle_distance_blocks`)
_BLOCK = None


# ---------------------------------------------------------------------- series
def padded(arrays: list, hold: bool = False) -> np.ndarray:
    """Stack 1-D arrays of different lengths into (E, T_max): after each one's end NaN, or with
    ``hold`` its last value (numpy only: no result needs matplotlib)."""
    T = max(len(a) for a in arrays)
    out = np.full((len(arrays), T), np.nan)
    for k, a in enumerate(arrays):
        out[k, : len(a)] = a
        if hold and 0 < len(a) < T:
            out[k, len(a):] = a[-1]
    return out


def band(values: np.ndarray) -> tuple:
    """(median, 25th, 75th percentile) over axis 0, ignoring NaN."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns stay NaN
        q25, q50, q75 = np.nanpercentile(values, [25, 50, 75], axis=0)
    return q50, q25, q75


@dataclass
class EpisodeSeries:
    """Samples of one episode. Length ``T + 1`` (``t_k``, k = 0..T): ``e_p``, ``e_R``,
    ``potential`` (V_c), ``body_clearance``, ``obstacle_clearance`` (inf when nothing to clear),
    ``body_hits``, ``obstacle_hits`` (colliding pairs now). Length ``T`` (step k -> k + 1):
    ``effort`` and ``violation``. ``positions`` (T + 1, n, 3) / ``rotations`` when kept."""

    seed: int
    dt: float
    e_p: np.ndarray
    e_R: np.ndarray
    potential: np.ndarray
    body_clearance: np.ndarray
    obstacle_clearance: np.ndarray
    body_hits: np.ndarray
    obstacle_hits: np.ndarray
    effort: np.ndarray
    violation: np.ndarray
    env_collisions: int = 0
    positions: np.ndarray | None = None
    rotations: np.ndarray | None = None

    @property
    def steps(self) -> int:
        return int(self.e_p.shape[0]) - 1

    @property
    def t(self) -> np.ndarray:
        return np.arange(self.steps + 1) * self.dt

    def save(self, path: str) -> None:
        """Every field into the ``.npz`` file ``path``, written whole or not at all."""
        buf = io.BytesIO()
        np.savez_compressed(buf, **{f.name: np.asarray(getattr(self, f.name))
                                    for f in dataclasses.fields(self)
                                    if getattr(self, f.name) is not None})
        write_atomic(path, buf.getvalue())

    @classmethod
    def load(cls, path: str) -> "EpisodeSeries":
        """The series :meth:`save` wrote to ``path``."""
        with np.load(path) as z:
            kw = {k: z[k] for k in z.files}
        kw["seed"], kw["dt"] = int(kw["seed"]), float(kw["dt"])
        kw["env_collisions"] = int(kw["env_collisions"])
        return cls(**kw)

    def clearance(self, body_collisions: bool) -> np.ndarray:
        """Clearance to whatever counts as a collision (SPEC 7); NaN where nothing counts."""
        c = self.obstacle_clearance
        if body_collisions:
            c = np.minimum(c, self.body_clearance)
        return np.where(np.isinf(c), np.nan, c)


class EpisodeRecorder:
    """Samples an env (a ParallelEnv of ``envs.rigid_body_sync_v0``) into an
    :class:`EpisodeSeries`: call :meth:`sample` after ``reset`` and after every ``step``."""

    def __init__(self, env, seed: int, keep_poses: bool = False):
        self.env = env.unwrapped if hasattr(env, "unwrapped") else env
        cfg = self.env.config
        self.seed = int(seed)
        self.keep_poses = keep_poses
        self._r = cfg.collision_radius
        self._obstacles = np.asarray(cfg.obstacles, dtype=float).reshape(-1, 4)
        self._forbidden = self.env.action_model.forbidden
        self._planar = cfg.planar
        self._dt = cfg.dt
        self._body_counts = bool(cfg.collisions)
        self._agent0 = self.env.possible_agents[0]
        self._rows = []
        self._twists = []
        self._poses = []
        self._env_collisions = 0

    def sample(self, infos: dict) -> None:
        info = infos[self._agent0]
        p, R = self.env.poses()
        bc, bh = body_clearance(p, self._r)
        oc, oh = obstacle_clearance(p, self._obstacles, self._r)
        self._rows.append((info["position_error"], info["attitude_error"],
                           max(info["potential"], 0.0), bc, oc, bh if self._body_counts else 0,
                           oh))
        self._env_collisions = int(info["collisions"])
        if len(self._rows) > 1:  # after a step: the twist held over it
            self._twists.append(self.env.twists)
        if self.keep_poses:
            self._poses.append((p, R))

    def finish(self) -> EpisodeSeries:
        cols = list(zip(*self._rows))
        n = self.env.config.n_agents
        tw = np.array(self._twists).reshape(-1, n, 6)
        return EpisodeSeries(
            seed=self.seed, dt=self._dt, e_p=np.array(cols[0]), e_R=np.array(cols[1]),
            potential=np.array(cols[2]), body_clearance=np.array(cols[3]),
            obstacle_clearance=np.array(cols[4]), body_hits=np.array(cols[5], dtype=np.int64),
            obstacle_hits=np.array(cols[6], dtype=np.int64),
            effort=effort_per_step(tw, self._dt),
            violation=constraint_violation(tw, self._forbidden, self._planar),
            env_collisions=self._env_collisions,
            positions=np.array([q[0] for q in self._poses]) if self.keep_poses else None,
            rotations=np.array([q[1] for q in self._poses]) if self.keep_poses else None)


# ---------------------------------------------------------------------- per episode
def _finite_min(x) -> float:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return float(x.min()) if x.size else NAN


def summarize(series: EpisodeSeries, cfg) -> dict:
    """One row of SPEC 7 metrics for ``series`` run under config ``cfg`` (see module doc)."""
    s = series
    body_coll = int(s.body_hits.sum())
    obst_coll = int(s.obstacle_hits.sum())
    collided = body_coll + obst_coll > 0 or s.env_collisions > 0
    tts = time_to_sync(s.e_p, s.e_R, cfg.eps_p, cfg.eps_R, s.dt)
    first, frac = first_sync(s.e_p, s.e_R, cfg.eps_p, cfg.eps_R, s.dt)
    synced = bool(s.e_p[-1] < cfg.eps_p and s.e_R[-1] < cfg.eps_R)
    dV = np.diff(s.potential)
    return _rounded({
        "seed": s.seed,
        "success": bool(synced and not collided),
        "synchronized": synced,
        "time_to_sync": tts,
        "first_sync_time": first,
        "sync_fraction_after_first": frac,
        "steps": s.steps,
        "duration": s.steps * s.dt,
        "final_e_p": float(s.e_p[-1]),
        "final_e_R": float(s.e_R[-1]),
        "collided": bool(collided),
        "collisions": body_coll + obst_coll,
        "body_collisions": body_coll,
        "obstacle_collisions": obst_coll,
        "env_collisions": int(s.env_collisions),
        "min_clearance": _finite_min(s.clearance(bool(cfg.collisions))),
        "min_body_clearance": _finite_min(s.body_clearance),
        "min_obstacle_clearance": _finite_min(s.obstacle_clearance),
        "effort": float(s.effort.sum()),
        "effort_per_body": float(s.effort.sum()) / cfg.n_agents,
        "effort_after_first_sync": _effort_after(s.effort, first, s.dt),
        "constraint_violation": float(s.violation.max(initial=0.0)),
        "initial_potential": float(s.potential[0]),
        "final_potential": float(s.potential[-1]),
        "max_potential_increase": float(dV.max()) if dV.size else 0.0,
    })


def _effort_after(effort, first: float, dt: float) -> float:
    """Effort of the steps from the first synchronized sample on (0 if never synchronized):
    what a policy spends keeping, or hovering across, the thresholds."""
    if not math.isfinite(first):
        return 0.0
    return float(np.asarray(effort)[int(round(first / dt)):].sum())


def _rounded(row: dict) -> dict:
    """Float values of ``row`` to 12 significant digits (module doc); ints, bools, NaN kept."""
    return {k: float(f"{v:.12g}") if isinstance(v, float) and math.isfinite(v) else v
            for k, v in row.items()}


#: the keys of a :func:`summarize` row, in CSV column order
ROW_FIELDS = (
    "seed", "success", "synchronized", "time_to_sync", "first_sync_time",
    "sync_fraction_after_first", "steps", "duration", "final_e_p",
    "final_e_R", "collided", "collisions", "body_collisions", "obstacle_collisions",
    "env_collisions", "min_clearance", "min_body_clearance", "min_obstacle_clearance", "effort",
    "effort_per_body", "effort_after_first_sync", "constraint_violation", "initial_potential",
    "final_potential", "max_potential_increase")
_BOOL_FIELDS = frozenset({"success", "synchronized", "collided"})
_INT_FIELDS = frozenset({"seed", "steps", "collisions", "body_collisions", "obstacle_collisions",
                         "env_collisions"})


def row_from_strings(record: dict) -> dict:
    """A :func:`summarize` row back from its CSV strings (``True``, ``12``, ``7.05``, ``nan``)."""
    def value(k, text):
        if k in _BOOL_FIELDS:
            if text not in ("True", "False"):
                raise ValueError(f"episodes.csv: {k} must be True or False, got {text!r}")
            return text == "True"
        return int(text) if k in _INT_FIELDS else float(text)

    return {k: value(k, record[k]) for k in ROW_FIELDS}


# ---------------------------------------------------------------------- over episodes
def _quantiles(x) -> tuple:
    x = np.asarray([v for v in x if v is not None and math.isfinite(v)], dtype=float)
    if x.size == 0:
        return NAN, NAN, NAN
    q25, q50, q75 = np.percentile(x, [25, 50, 75])
    return float(q50), float(q25), float(q75)


def aggregate(rows: list) -> dict:
    """Summary over episode rows: rates, median and IQR (25th-75th percentile) of time to sync
    over the episodes that synchronized, collision rates, smallest clearance, mean effort, ..."""
    if not rows:
        raise ValueError("aggregate: no episodes")
    E = len(rows)

    def rate(key):
        return sum(bool(r[key]) for r in rows) / E

    tts, tts25, tts75 = _quantiles([r["time_to_sync"] for r in rows])
    first, first25, first75 = _quantiles([r["first_sync_time"] for r in rows])
    frac = _quantiles([r["sync_fraction_after_first"] for r in rows])[0]
    ep, ep25, ep75 = _quantiles([r["final_e_p"] for r in rows])
    eR, eR25, eR75 = _quantiles([r["final_e_R"] for r in rows])
    clear_med = _quantiles([r["min_clearance"] for r in rows])[0]
    return {
        "episodes": E,
        "success_rate": rate("success"),
        "sync_rate": rate("synchronized"),
        "time_to_sync_median": tts, "time_to_sync_q25": tts25, "time_to_sync_q75": tts75,
        "first_sync_time_median": first, "first_sync_time_q25": first25,
        "first_sync_time_q75": first75,
        "sync_fraction_after_first_median": frac,
        "collision_rate": rate("collided"),
        "body_collision_rate": sum(r["body_collisions"] > 0 for r in rows) / E,
        "obstacle_collision_rate": sum(r["obstacle_collisions"] > 0 for r in rows) / E,
        "collisions_total": sum(r["collisions"] for r in rows),
        "min_clearance": _finite_min([r["min_clearance"] for r in rows]),
        "min_clearance_median": clear_med,
        "final_e_p_median": ep, "final_e_p_q25": ep25, "final_e_p_q75": ep75,
        "final_e_R_median": eR, "final_e_R_q25": eR25, "final_e_R_q75": eR75,
        "effort_mean": float(np.mean([r["effort"] for r in rows])),
        "effort_per_body_mean": float(np.mean([r["effort_per_body"] for r in rows])),
        "effort_after_first_sync_share": (
            float(sum(r["effort_after_first_sync"] for r in rows)
                  / max(sum(r["effort"] for r in rows), 1e-300))),
        "constraint_violation_max": max(r["constraint_violation"] for r in rows),
        "max_potential_increase": max(r["max_potential_increase"] for r in rows),
    }
