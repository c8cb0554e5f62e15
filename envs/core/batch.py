"""``BatchSim``: the whole simulation on a batch of envs x bodies, no Gymnasium or PettingZoo.

One compiled call per step decodes the padded actions into body twists (SPEC 4), integrates them
exactly on SE(3) (SPEC 2), senses (layout.py), scores ``V_i`` (SPEC 6), measures the errors
(SPEC 7) and computes rewards, for every env. Rewards (``reward_mode``):

- ``potential``: ``r_i = -reward_scale * V_i * dt`` (a running cost);
- ``progress``: ``r_i = reward_scale * (V_i(t) - V_i(t + dt))`` (potential-based shaping);
- ``global``: every body gets ``-reward_scale * mean_j V_j * dt`` (fully cooperative);

each ``U`` in ``V_i`` capped at ``u_cap``; then minus ``effort_weight * (|v_i|^2 + |w_i|^2) dt``
and minus ``collision_penalty`` for each body in a collision (``global``: the mean of both over
bodies). A collision terminates the env; ``max_steps`` truncates it.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .constraints import ActionModel
from .initial import pose_problem, sample_poses
from .layout import ObservationLayout
from .metrics import errors_env
from .sensing import sense_env
from .so3 import se3_step_1

REWARD_CODES = {"potential": 0, "progress": 1, "global": 2}


@njit(cache=True)
def _step_kernel(p, R, actions, basis, dt, offsets, indptr, nbr, wts, centres, radii, v_c, w_c,
                 r, R_avoid, S, c_att, u_cap, collisions, k_near, k_obs, max_deg, force_grid,
                 mode, scale, effort_w, penalty, active,
                 twist, obs, V, clear, hit, ep, eR, rew):
    E, n = p.shape[0], p.shape[1]
    Rt = np.empty((3, 3))
    pt = np.empty(3)
    qb = np.empty((n, 4))
    zb = np.empty((n, 3))
    Vprev = np.empty(n)
    effort = np.empty(n)
    for e in range(E):
        if not active[e]:
            continue
        for i in range(n):
            # decode: twist = basis_i @ clip(a, -1, 1)  (SPEC 4)
            for k in range(6):
                acc = 0.0
                for c in range(6):
                    a = actions[e, i, c]
                    a = -1.0 if a < -1.0 else (1.0 if a > 1.0 else a)
                    acc += basis[i, k, c] * a
                twist[e, i, k] = acc
            se3_step_1(R[e, i], p[e, i], twist[e, i, :3], twist[e, i, 3:], dt, Rt, pt)
            R[e, i] = Rt
            p[e, i] = pt
            s = 0.0
            for k in range(6):
                s += twist[e, i, k] * twist[e, i, k]
            effort[i] = s * dt
            Vprev[i] = V[e, i]
        sense_env(p[e], R[e], offsets, indptr, nbr, wts, centres, radii, v_c, w_c, r, R_avoid, S,
                  c_att, u_cap, collisions, k_near, k_obs, max_deg, obs[e], V[e], clear[e],
                  hit[e], force_grid)
        ep[e], eR[e] = errors_env(p[e], R[e], offsets, qb, zb)
        if mode == 2:
            tot = 0.0
            for i in range(n):
                tot += scale * V[e, i] * dt + effort_w * effort[i] + (penalty if hit[e, i] else 0.0)
            for i in range(n):
                rew[e, i] = -tot / n
        else:
            for i in range(n):
                if mode == 0:
                    x = -scale * V[e, i] * dt
                else:
                    x = scale * (Vprev[i] - V[e, i])
                x -= effort_w * effort[i]
                if hit[e, i]:
                    x -= penalty
                rew[e, i] = x


class BatchSim:
    """State and dynamics of ``num_envs`` copies of one :class:`envs.config.Config`.

    Arrays (``E`` envs, ``n`` bodies): ``p`` (E, n, 3), ``R`` (E, n, 3, 3), ``twist`` (E, n, 6)
    last applied body twists, ``obs`` (E, n, D) float32, ``V`` (E, n) shares, ``clearance``
    (E, n), ``hit`` (E, n) in collision now, ``e_p``/``e_R`` (E,), ``t`` (E,) steps taken,
    ``collisions`` (E,) bodies found in collision so far, ``terminated``/``truncated`` (E,).
    Actions are padded to (E, n, 6): body ``i`` uses its first ``action_model.sizes[i]`` entries.
    """

    def __init__(self, cfg, num_envs: int = 1, force_grid: bool = False):
        self.cfg = cfg
        self.num_envs = E = int(num_envs)
        self.n = n = cfg.n_agents
        self.action_model = ActionModel.build(cfg.constraints, cfg.planar, cfg.v_max, cfg.w_max)
        self.layout = ObservationLayout(cfg.graph.max_degree, cfg.n_nearby, cfg.n_obstacle_slots)
        self._csr = cfg.graph.csr()
        self._centres = np.ascontiguousarray(cfg.obstacle_centres)
        self._radii = np.ascontiguousarray(cfg.obstacle_radii)
        self._force_grid = bool(force_grid)
        self.p = np.zeros((E, n, 3))
        self.R = np.tile(np.eye(3), (E, n, 1, 1))
        self.twist = np.zeros((E, n, 6))
        self.obs = np.zeros((E, n, self.layout.size), dtype=np.float32)
        self.V = np.zeros((E, n))
        self.clearance = np.zeros((E, n))
        self.hit = np.zeros((E, n), dtype=np.bool_)
        self.e_p = np.zeros(E)
        self.e_R = np.zeros(E)
        self.rewards = np.zeros((E, n))
        self.t = np.zeros(E, dtype=np.int64)
        self.collisions = np.zeros(E, dtype=np.int64)
        self.terminated = np.zeros(E, dtype=np.bool_)
        self.truncated = np.zeros(E, dtype=np.bool_)

    # ------------------------------------------------------------------ reset
    def reset(self, rng: np.random.Generator, env_ids=None, positions=None, rotations=None):
        """Reset the envs ``env_ids`` (default all): sampled from ``rng``, or the given poses.

        Given ``positions`` (n, 3) / ``rotations`` (n, 3, 3) apply to every reset env and are
        validated first (``ValueError`` names the body; nothing changes on error). A missing one
        is sampled.
        """
        ids = np.arange(self.num_envs) if env_ids is None else np.atleast_1d(env_ids)
        fixed_p = None if positions is None else np.array(positions, dtype=float)
        fixed_R = None if rotations is None else np.array(rotations, dtype=float)
        if fixed_p is not None or fixed_R is not None:
            p0, R0 = sample_poses(self.cfg, rng) if (fixed_p is None or fixed_R is None) \
                else (None, None)
            cp = fixed_p if fixed_p is not None else p0
            cR = fixed_R if fixed_R is not None else R0
            problem = pose_problem(self.cfg, cp, cR)
            if problem is not None:
                raise ValueError(f"reset options: {problem}")
        for e in ids:
            if fixed_p is not None and fixed_R is not None:
                pe, Re = fixed_p, fixed_R
            else:
                ps, Rs = sample_poses(self.cfg, rng)
                pe = fixed_p if fixed_p is not None else ps
                Re = fixed_R if fixed_R is not None else Rs
                if pose_problem(self.cfg, pe, Re) is not None:
                    raise ValueError(f"reset options: {pose_problem(self.cfg, pe, Re)}")
            self.p[e] = pe
            self.R[e] = Re
        self.twist[ids] = 0.0
        self.t[ids] = 0
        self.collisions[ids] = 0
        self.terminated[ids] = False
        self.truncated[ids] = False
        self.rewards[ids] = 0.0
        self._sense(ids)
        return self.obs

    def _sense(self, ids):
        c = self.cfg
        indptr, nbr, wts = self._csr
        qb = np.empty((self.n, 4))
        zb = np.empty((self.n, 3))
        for e in ids:
            sense_env(self.p[e], self.R[e], c.offsets, indptr, nbr, wts, self._centres,
                      self._radii, c.v_c, c.w_c, c.collision_radius, c.avoidance_radius,
                      c.sensing_radius, c.c_att, c.u_cap, c.collisions, c.n_nearby,
                      c.n_obstacle_slots, self.layout.block("neighbours").slots, self.obs[e],
                      self.V[e], self.clearance[e], self.hit[e], self._force_grid)
            self.e_p[e], self.e_R[e] = errors_env(self.p[e], self.R[e], c.offsets, qb, zb)

    # ------------------------------------------------------------------ step
    def step(self, actions: np.ndarray, active=None) -> None:
        """Advance the envs flagged in ``active`` (default: all not done) by one ``dt``.

        ``actions`` (E, n, 6) float64, padded; values are clipped to [-1, 1]. Results land in the
        state arrays (``obs``, ``rewards``, ``terminated``, ...). Validation is the caller's.
        """
        c = self.cfg
        if active is None:
            active = ~(self.terminated | self.truncated)
        indptr, nbr, wts = self._csr
        _step_kernel(self.p, self.R, actions, self.action_model.basis, c.dt, c.offsets, indptr,
                     nbr, wts, self._centres, self._radii, c.v_c, c.w_c, c.collision_radius,
                     c.avoidance_radius, c.sensing_radius, c.c_att, c.u_cap, c.collisions,
                     c.n_nearby, c.n_obstacle_slots, self.layout.block("neighbours").slots,
                     self._force_grid, REWARD_CODES[c.reward_mode], c.reward_scale,
                     c.effort_weight, c.collision_penalty, active, self.twist, self.obs, self.V,
                     self.clearance, self.hit, self.e_p, self.e_R, self.rewards)
        self.t[active] += 1
        self.collisions[active] += self.hit[active].sum(axis=1)
        self.terminated[active] = self.hit[active].any(axis=1)
        self.truncated[active] = (self.t[active] >= c.max_steps) & ~self.terminated[active]

    @property
    def synchronized(self) -> np.ndarray:
        """(E,) ``e_p < eps_p and e_R < eps_R`` (SPEC 7)."""
        return (self.e_p < self.cfg.eps_p) & (self.e_R < self.cfg.eps_R)
