"""``BatchSim``: the whole simulation on a batch of envs x bodies, no Gymnasium or PettingZoo.

One compiled call per step decodes the padded actions into body twists (SPEC 4), integrates them
exactly on SE(3) (SPEC 2), senses (layout.py), scores ``V_i`` (SPEC 6), measures the errors
(SPEC 7), computes rewards and updates the step counts and episode flags, for every env. Its
constants are packed into one float and one int array (:func:`_pack`): each array argument costs
~50 ns to pass, which matters for small envs. Rewards (``reward_mode``):

- ``potential``: ``r_i = -reward_scale * V_i * dt`` (a running cost);
- ``progress``: ``r_i = reward_scale * (V_i(t) - V_i(t + dt))`` (potential-based shaping);
- ``global``: every body gets ``-reward_scale * mean_j V_j * dt`` (fully cooperative);
- ``log_progress``: ``r_i = reward_scale * (log(V_i(t) + c) - log(V_i(t + dt) + c))`` with
  ``c = log_progress_c`` (SPEC 6, for learning: ``V`` is quadratic in the errors, so under the two
  modes above the last factor of ten of precision that ``eps_p``/``eps_R`` demand is worth almost
  nothing; the log makes every halving of ``V_i`` worth the same, ``log 2``, down to ``V_i ~ c``);

each ``U`` in ``V_i`` capped at ``u_cap``; then minus ``effort_weight * (|v_i|^2 + |w_i|^2) dt``
and minus ``collision_penalty`` for each body in a collision (``global``: the mean of both over
bodies). A collision terminates the env; ``max_steps`` truncates it.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .constraints import ActionModel
from .initial import pose_problem, sample_poses
from .layout import ObservationLayout
from .metrics import errors_env, errors_env_ws, errors_workspace_jit
from .sensing import sense_env, sense_env_ws, sense_workspace_jit
from .so3 import se3_step_1

REWARD_CODES = {"potential": 0, "progress": 1, "global": 2, "log_progress": 3}


# Layout of the packed constants (the kernel takes few arguments: each costs ~50 ns to unbox).
_F_DT, _F_R, _F_RAVOID, _F_S, _F_CATT, _F_UCAP, _F_SCALE, _F_EFFORT, _F_PENALTY, _F_LOGC = \
    range(10)
_F_VC = 10  # v_c (3), then w_c (3)
_F_ARRAYS = 16  # then basis (n, 6, 6), offsets (n, 3), weights (nnz), centres (K, 3), radii (K)
_I_COLL, _I_KNEAR, _I_KOBS, _I_MAXDEG, _I_GRID, _I_MODE, _I_MAXSTEPS, _I_K, _I_NNZ = range(9)
_I_ARRAYS = 9  # then indptr (n + 1), nbr (nnz)


def _pack(cfg, basis, csr, force_grid):
    """Float and int constants of ``cfg`` for :func:`_step_kernel`, in the layout above."""
    indptr, nbr, wts = csr
    fc = np.concatenate([
        [cfg.dt, cfg.collision_radius, cfg.avoidance_radius, cfg.sensing_radius, cfg.c_att,
         cfg.u_cap, cfg.reward_scale, cfg.effort_weight, cfg.collision_penalty,
         cfg.log_progress_c],
        cfg.v_c, cfg.w_c, np.ravel(basis), np.ravel(cfg.offsets), wts,
        np.ravel(cfg.obstacle_centres), cfg.obstacle_radii]).astype(np.float64)
    ic = np.concatenate([
        [int(cfg.collisions), cfg.n_nearby, cfg.n_obstacle_slots, cfg.graph.max_degree,
         int(force_grid), REWARD_CODES[cfg.reward_mode], cfg.max_steps,
         len(cfg.obstacle_radii), len(nbr)], indptr, nbr]).astype(np.int64)
    return fc, ic


@njit(cache=True)
def _step_kernel(p, R, actions, active, auto, fc, ic, twist, obs, V, clear, hit, ep, eR, rew,
                 t, ncoll, terminated, truncated):
    """One step of every active env (all not done when ``auto``), bookkeeping included."""
    E, n = p.shape[0], p.shape[1]
    dt = fc[_F_DT]
    r = fc[_F_R]
    R_avoid = fc[_F_RAVOID]
    S = fc[_F_S]
    c_att = fc[_F_CATT]
    u_cap = fc[_F_UCAP]
    scale = fc[_F_SCALE]
    effort_w = fc[_F_EFFORT]
    penalty = fc[_F_PENALTY]
    log_c = fc[_F_LOGC]
    v_c = fc[_F_VC:_F_VC + 3]
    w_c = fc[_F_VC + 3:_F_VC + 6]
    collisions = ic[_I_COLL] != 0
    k_near = ic[_I_KNEAR]
    k_obs = ic[_I_KOBS]
    max_deg = ic[_I_MAXDEG]
    force_grid = ic[_I_GRID] != 0
    mode = ic[_I_MODE]
    max_steps = ic[_I_MAXSTEPS]
    K = ic[_I_K]
    nnz = ic[_I_NNZ]
    o = _F_ARRAYS
    basis = fc[o:o + 36 * n].reshape((n, 6, 6))
    o += 36 * n
    offsets = fc[o:o + 3 * n].reshape((n, 3))
    o += 3 * n
    wts = fc[o:o + nnz]
    o += nnz
    centres = fc[o:o + 3 * K].reshape((K, 3))
    o += 3 * K
    radii = fc[o:o + K]
    indptr = ic[_I_ARRAYS:_I_ARRAYS + n + 1]
    nbr = ic[_I_ARRAYS + n + 1:_I_ARRAYS + n + 1 + nnz]
    Rt = np.empty((3, 3))
    pt = np.empty(3)
    a = np.empty(6)
    Vprev = np.empty(n)
    effort = np.empty(n)
    sws = sense_workspace_jit(n, k_near, k_obs)
    ews = errors_workspace_jit(n)
    for e in range(E):
        if auto:
            if terminated[e] or truncated[e]:
                continue
        elif not active[e]:
            continue
        for i in range(n):
            # decode: twist = basis_i @ clip(a, -1, 1)  (SPEC 4)
            for c in range(6):
                x = actions[e, i, c]
                a[c] = -1.0 if x < -1.0 else (1.0 if x > 1.0 else x)
            for k in range(6):
                acc = 0.0
                for c in range(6):
                    acc += basis[i, k, c] * a[c]
                twist[e, i, k] = acc
            se3_step_1(R[e, i], p[e, i], twist[e, i, :3], twist[e, i, 3:], dt, Rt, pt)
            R[e, i] = Rt
            p[e, i] = pt
            s = 0.0
            for k in range(6):
                s += twist[e, i, k] * twist[e, i, k]
            effort[i] = s * dt
            Vprev[i] = V[e, i]
        sense_env_ws(p[e], R[e], offsets, indptr, nbr, wts, centres, radii, v_c, w_c, r, R_avoid,
                     S, c_att, u_cap, collisions, k_near, k_obs, max_deg, obs[e], V[e], clear[e],
                     hit[e], force_grid, sws)
        ep[e], eR[e] = errors_env_ws(p[e], R[e], offsets, ews)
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
                elif mode == 1:
                    x = scale * (Vprev[i] - V[e, i])
                else:
                    x = scale * (math.log(Vprev[i] + log_c) - math.log(V[e, i] + log_c))
                x -= effort_w * effort[i]
                if hit[e, i]:
                    x -= penalty
                rew[e, i] = x
        nh = 0
        for i in range(n):
            nh += hit[e, i]
        t[e] += 1
        ncoll[e] += nh
        terminated[e] = nh > 0
        truncated[e] = t[e] >= max_steps and nh == 0


def seeded_rng(seed: int) -> np.random.Generator:
    """The generator of ``gymnasium.utils.seeding.np_random(seed)`` (PCG64 on
    ``SeedSequence(seed)``), without Gymnasium: what ``ParallelEnv.reset(seed=seed)`` draws from."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed)))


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
        self._fc, self._ic = _pack(cfg, self.action_model.basis, self._csr, self._force_grid)
        self._no_active = np.zeros(E, dtype=np.bool_)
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
    def reset(self, rng=None, env_ids=None, positions=None, rotations=None):
        """Reset the envs ``env_ids`` (default all): sampled, or the given poses.

        ``rng``: one ``np.random.Generator`` drawn from for every reset env in turn, or a
        sequence of generators, one per reset env (how a vector env keeps each env's stream
        apart). :func:`seeded_rng` gives the generator ``ParallelEnv.reset(seed=s)`` uses, so an
        env reset from ``seeded_rng(s)`` starts as that env does. Given ``positions`` (n, 3) /
        ``rotations`` (n, 3, 3) apply to every reset env and are validated first (``ValueError``
        names the body; nothing changes on error). A missing one is sampled.
        """
        ids = np.arange(self.num_envs) if env_ids is None else np.atleast_1d(env_ids)
        if ids.dtype.kind not in "iu" or ids.ndim != 1 or \
                np.any((ids < 0) | (ids >= self.num_envs)):
            raise ValueError(f"reset: env_ids must be integers in [0, {self.num_envs}), got "
                             f"{env_ids!r}")
        fixed_p = None if positions is None else np.array(positions, dtype=float)
        fixed_R = None if rotations is None else np.array(rotations, dtype=float)
        if isinstance(rng, np.random.Generator):
            rngs = [rng] * len(ids)
        elif rng is None:
            if fixed_p is None or fixed_R is None:
                raise ValueError("reset: give rng (a numpy Generator, or one per reset env) to "
                                 "sample the missing positions or rotations")
            rngs = [None] * len(ids)
        else:
            rngs = list(rng)
            if len(rngs) != len(ids) or not all(isinstance(g, np.random.Generator) for g in rngs):
                raise ValueError(f"reset: rng must be a numpy Generator or {len(ids)} of them (one "
                                 f"per reset env), got {rng!r}")
        poses = []
        for g in rngs:  # draw and validate every env before writing any: state unchanged on error
            if fixed_p is None or fixed_R is None:
                ps, Rs = sample_poses(self.cfg, g)
            pe = fixed_p if fixed_p is not None else ps
            Re = fixed_R if fixed_R is not None else Rs
            problem = pose_problem(self.cfg, pe, Re)
            if problem is not None:
                raise ValueError(f"reset options: {problem}")
            poses.append((pe, Re))
        for e, (pe, Re) in zip(ids, poses):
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
        """Advance the envs flagged in ``active`` (E,) bool (default: all not done) by one ``dt``.

        ``actions`` (E, n, 6) float64, padded; values are clipped to [-1, 1]. Results land in the
        state arrays (``obs``, ``rewards``, ``t``, ``collisions``, ``terminated``, ...), all
        updated by one compiled call. Validation of ``actions`` is the caller's.
        """
        auto = active is None
        if not auto:
            active = np.asarray(active, dtype=np.bool_)
            if active.shape != (self.num_envs,):
                raise ValueError(f"step: active must have shape ({self.num_envs},), got "
                                 f"{active.shape}")
        _step_kernel(self.p, self.R, actions, self._no_active if auto else active, auto,
                     self._fc, self._ic, self.twist, self.obs, self.V, self.clearance, self.hit,
                     self.e_p, self.e_R, self.rewards, self.t, self.collisions, self.terminated,
                     self.truncated)

    @property
    def synchronized(self) -> np.ndarray:
        """(E,) ``e_p < eps_p and e_R < eps_R`` (SPEC 7)."""
        return (self.e_p < self.cfg.eps_p) & (self.e_R < self.cfg.eps_R)
