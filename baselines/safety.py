"""A safety filter for any policy: a discrete-time control-barrier projection of each body's
velocity, from what the body observes (SPEC 2, 4).

For one step of the zero-order hold a body moves by ``Delta = R_i J(w_i dt) v_i dt`` (SPEC 2). For
any unit vector ``u``, ``|y| >= u . y``, so with ``u_ij`` the observed direction from body ``i``
to body ``j`` and ``d_ij`` their distance, the distance after the step satisfies
``d'_ij >= d_ij - u_ij . Delta_i - u_ji . Delta_j``. Each body therefore keeps its own share:
``u_ij . J(w_i dt) v_i dt <= (beta / 2) max(d_ij - r_s, 0)`` for every nearby body (when bodies
collide) and ``u_ik . J v dt <= beta max(d_ik - r_s, 0)`` for every observed obstacle surface
(``d_ik`` the distance to it; a sphere's distance after a move is at least ``d_ik - u_ik . Delta``),
with ``r_s = r + margin`` and ``beta = rate`` in (0, 1]. If both bodies of a pair filter, the gap
``d - r_s`` shrinks at most by the factor ``1 - beta`` per step: ``d`` never reaches ``r_s > r``,
and a gap already below ``r_s`` never shrinks, so no collision occurs from a valid start. These
are linear constraints ``a . v <= b`` with ``b >= 0``, so ``v = 0`` always satisfies them.

The filter keeps the policy's angular velocity and replaces its linear velocity ``v`` by a
feasible one close to it: a few rounds of simultaneous projection onto the violated half-spaces
inside the allowed directions (``P_i``, so constraints stay satisfied, SPEC 4), then one scaling
``v <- s v``, ``s in [0, 1]``, that makes every constraint hold exactly (``b >= 0``). A body whose
``nearby`` (or ``obstacles``) slots are all full while there are more bodies (obstacles) than
slots cannot see beyond its farthest slot; it then also limits ``|v| dt`` to the share of the
farthest observed gap, which covers an unseen neighbour. Bodies beyond ``sensing_radius`` cannot
close the gap in one step (checked when the filter is built).
"""
from __future__ import annotations

import contextlib
import math
from typing import ClassVar

import numpy as np
from numba import njit

from envs.config import real_array
from envs.core import compile_notice, noticed, serve_with_core
from envs.core.so3 import exp_coefficients

from .base import GainError, GainRange, Policy, computes_arrays, require_sensing, twist

# its kernels call so3.exp_coefficients: cached with the core's digest, so an edit of so3.py
# recompiles them
serve_with_core(__file__)

#: the least margin, in float32 steps (eps) of collision_radius: the filter's distances come from
#: float32 observations, each off by up to half a step of its size (about r where a gap closes);
#: bodies driven head-on collided with a margin of 1e-9 (0.04 steps at r = 0.2), none with 1e-7
#: (4 steps), so 64 keeps a wide berth
MARGIN_ULPS = 64
_NOTICE = "safety filter"  # its first-call compile notice (~5 s cold)
_NO_NOTICE = contextlib.nullcontext()


class SafetyFilter(Policy):
    """``SafetyFilter(env, inner)`` acts as ``inner`` with its velocities made safe (module doc);
    ``inner=None`` gives the bare filter, whose :meth:`filter_actions` maps padded actions."""

    name = "safety_filter"
    gain_ranges: ClassVar[dict] = {
        **Policy.gain_ranges,
        "margin": GainRange(open_low=True, why="the filter keeps d > r + margin > r; at least "
                            "64 float32 steps of r, checked with the env"),
        "rate": GainRange(open_low=True, high=1.0, why="the filter's beta in (0, 1]"),
        "rounds": GainRange(integer=True, why="projection rounds"),
    }

    def __init__(self, env, inner=None, **gains):
        if inner is not None and (not callable(getattr(inner, "act_array", None)) and
                                  not callable(getattr(inner, "act", None)) or
                                  isinstance(inner, Policy) and not inner.implements_act()):
            raise TypeError(f"safety_filter: the wrapped policy needs act(observations, infos) "
                            f"or act_array(obs, infos), got {inner!r}")
        self.inner = inner
        super().__init__(env, **gains)
        if inner is not None:
            self.name = f"{getattr(inner, 'name', type(inner).__name__)}+filter"
        c = self.config
        self.r_s = c.collision_radius + self.gains["margin"]
        self.dt = c.dt
        self._body_unseen = c.collisions and c.n_nearby < c.n_agents - 1
        self._obst_unseen = c.n_obstacle_slots < len(c.obstacles)

    @classmethod
    def default_gains(cls) -> dict:
        return {"margin": 0.01, "rate": 0.5, "rounds": 4}

    @classmethod
    def for_env(cls, env, **gains) -> "SafetyFilter":
        return cls(env, None, **gains)

    def check_env(self) -> None:
        c, g = self.config, self.gains
        if not (0.0 < g["rate"] <= 1.0) or not g["margin"] > 0.0:
            raise ValueError(f"{self.name}: needs 0 < rate <= 1 and margin > 0, got {g}")
        floor = MARGIN_ULPS * float(np.finfo(np.float32).eps) * c.collision_radius
        if g["margin"] < floor:
            raise GainError(
                f"{self.name}: gain 'margin' must be >= {floor:.3g} ({MARGIN_ULPS} float32 "
                f"steps of collision_radius = {c.collision_radius:g}: the filter reads distances "
                f"from float32 observations, rounded by more than a smaller margin), got "
                f"{g['margin']!r}")
        require_sensing(self, "keeps clear of")
        speed = c.v_max * np.sqrt(3.0 - self.action_model.m.min()) * c.dt
        reach = c.sensing_radius - c.collision_radius - g["margin"]
        if 2.0 * speed >= reach:
            raise ValueError(
                f"{self.name}: two bodies can close {2 * speed:.3g} in one step, as much as the "
                f"gap {reach:.3g} at which they come into view (sensing_radius - r - margin); "
                "raise sensing_radius or lower v_max * dt")

    def reset(self) -> None:
        if self.inner is not None and hasattr(self.inner, "reset"):
            self.inner.reset()

    # ------------------------------------------------------------------ the filter
    def act_array(self, obs, infos=None) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        return self.filter_actions(obs, self._inner_padded(obs, infos))

    def _inner_padded(self, obs, infos) -> np.ndarray:
        """The wrapped policy's padded actions (n, 6): its ``act_array`` where that computes them
        (:func:`~baselines.base.computes_arrays`), else (any object with a
        ParallelEnv policy's ``act(observations, infos) -> actions``) its ``act``, checked."""
        if computes_arrays(self.inner):
            return self.inner.act_array(obs, infos)
        n = len(self.agents)
        if obs.shape != (n, self.layout.size):
            raise ValueError(f"{self.name}: a policy with act() only takes one env's observations "
                             f"({n}, {self.layout.size}), got {obs.shape}")
        acts = self.inner.act({a: obs[i].astype(np.float32) for i, a in enumerate(self.agents)},
                              infos)
        sizes = self.action_model.sizes
        padded = np.zeros((n, 6))
        for i, a in enumerate(self.agents):
            x = real_array(acts.get(a)) if isinstance(acts, dict) else None
            if x is None or x.shape != (sizes[i],) or not np.isfinite(x).all():
                got = acts.get(a) if isinstance(acts, dict) else acts
                raise ValueError(f"{self.name}: the wrapped policy's action of {a} must be "
                                 f"finite real numbers of shape ({sizes[i]},), got {got!r}")
            padded[i, :sizes[i]] = x
        return padded

    def filter_actions(self, obs, padded) -> np.ndarray:
        """Padded actions (..., n, 6) whose linear velocities satisfy the barrier constraints."""
        am = self.action_model
        tw = am.decode(padded)
        v = self.safe_velocity(np.asarray(obs, dtype=np.float64), tw[..., :3], tw[..., 3:])
        return am.encode(twist(v, tw[..., 3:]))

    def safe_velocity(self, obs, v, w) -> np.ndarray:
        """The filtered linear velocity (..., n, 3) for the wanted ``v`` and held ``w``."""
        obs2 = np.ascontiguousarray(obs.reshape(-1, obs.shape[-1]), dtype=np.float64)
        out = np.empty((obs2.shape[0], 3))
        with _NO_NOTICE if noticed(_NOTICE) else compile_notice(
                _NOTICE, seconds=10, what="the safety filter's kernel"):
            self._kernel(obs2, v, w, out)
        return out.reshape(v.shape)

    def _kernel(self, obs2, v, w, out) -> None:
        L, c, g = self.layout, self.config, self.gains
        n = c.n_agents
        near, obst = L.block("nearby"), L.block("obstacles")
        _filter_kernel(obs2, np.ascontiguousarray(v.reshape(-1, 3), dtype=np.float64),
                       np.ascontiguousarray(w.reshape(-1, 3), dtype=np.float64), n,
                       np.ascontiguousarray(self.action_model.projector), near.offset,
                       near.slots if c.collisions else 0, obst.offset, obst.slots,
                       self._body_unseen, self._obst_unseen, self.r_s, float(g["rate"]),
                       self.dt, int(g["rounds"]), out)


@njit(cache=True)
def displacement_row(x0, x1, x2, u0, u1, u2, b, c, dt):
    """``a = dt J(u)^T x``, so that ``a . v = x . J(u) v dt``: the part along ``x`` of the
    body-frame displacement of one exact step (SPEC 2) with ``u = w dt`` and ``b``, ``c`` SPEC 2's
    coefficients of ``|u|``. Uses ``J^T x = x - b (u x x) + c (u x (u x x))``
    (``hat(u)^T = -hat(u)``)."""
    y0, y1, y2 = u1 * x2 - u2 * x1, u2 * x0 - u0 * x2, u0 * x1 - u1 * x0
    z0, z1, z2 = u1 * y2 - u2 * y1, u2 * y0 - u0 * y2, u0 * y1 - u1 * y0
    return dt * (x0 - b * y0 + c * z0), dt * (x1 - b * y1 + c * z1), dt * (x2 - b * y2 + c * z2)


@njit(cache=True)
def _filter_kernel(obs, v_in, w_in, n, P, near_off, k_near, obst_off, k_obst, body_unseen,
                   obst_unseen, r_s, beta, dt, rounds, out):
    """:meth:`SafetyFilter.safe_velocity` for rows ``m`` (body ``m % n``) of flat arrays; each
    constraint's row is :func:`displacement_row` of its unit direction."""
    C = k_near + k_obst
    A = np.zeros((max(C, 1), 3))
    PA = np.zeros((max(C, 1), 3))
    bb = np.zeros(max(C, 1))
    inv = np.zeros(max(C, 1))
    for m in range(obs.shape[0]):
        i = m % n
        u0, u1, u2 = w_in[m, 0] * dt, w_in[m, 1] * dt, w_in[m, 2] * dt
        _, b, c = exp_coefficients(math.sqrt(u0 * u0 + u1 * u1 + u2 * u2))
        cap = math.inf
        q = 0
        for blk in range(2):
            off = near_off if blk == 0 else obst_off
            K = k_near if blk == 0 else k_obst
            share = 0.5 if blk == 0 else 1.0
            unseen = body_unseen if blk == 0 else obst_unseen
            full = K > 0
            far = 0.0
            for s in range(K):
                base = off + 4 * s
                if obs[m, base + 3] <= 0.5:
                    full = False
                    continue
                x0, x1, x2 = obs[m, base], obs[m, base + 1], obs[m, base + 2]
                d = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
                dd = max(d, 1e-12)
                x0, x1, x2 = x0 / dd, x1 / dd, x2 / dd
                A[q, 0], A[q, 1], A[q, 2] = displacement_row(x0, x1, x2, u0, u1, u2, b, c, dt)
                gap = beta * share * max(d - r_s, 0.0)
                bb[q] = gap
                far = max(far, gap)
                q += 1
            if unseen and full:
                cap = min(cap, far / dt)
        v0, v1, v2 = v_in[m, 0], v_in[m, 1], v_in[m, 2]
        if q > 0:
            for k in range(q):
                for a in range(3):
                    PA[k, a] = P[i, a, 0] * A[k, 0] + P[i, a, 1] * A[k, 1] + P[i, a, 2] * A[k, 2]
                nrm = PA[k, 0] * PA[k, 0] + PA[k, 1] * PA[k, 1] + PA[k, 2] * PA[k, 2]
                inv[k] = 1.0 / nrm if nrm > 1e-300 else 0.0
            for _ in range(rounds):  # simultaneous projection onto the violated half-spaces
                d0 = d1 = d2 = 0.0
                cnt = 0
                for k in range(q):
                    ex = A[k, 0] * v0 + A[k, 1] * v1 + A[k, 2] * v2 - bb[k]
                    if ex > 0.0:
                        cnt += 1
                        f = ex * inv[k]
                        d0 += f * PA[k, 0]
                        d1 += f * PA[k, 1]
                        d2 += f * PA[k, 2]
                if cnt == 0:
                    break
                v0 -= d0 / cnt
                v1 -= d1 / cnt
                v2 -= d2 / cnt
            # one scaling makes every row hold exactly: s a.v <= b for s <= b / a.v (b >= 0)
            sc = 1.0
            for k in range(q):
                av = A[k, 0] * v0 + A[k, 1] * v1 + A[k, 2] * v2
                if av > bb[k]:
                    sc = min(sc, bb[k] / av)
            sc = max(sc, 0.0)
            v0, v1, v2 = v0 * sc, v1 * sc, v2 * sc
        speed = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        if speed > cap:
            f = cap / speed
            v0, v1, v2 = v0 * f, v1 * f, v2 * f
        out[m, 0] = v0
        out[m, 1] = v1
        out[m, 2] = v2
