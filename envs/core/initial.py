"""Initial poses: seeded sampling, and validation of given ones (SPEC 1, 4).

``lattice``: bodies on randomly chosen sites of a cubic (planar: square) lattice of spacing
``init_spacing`` around ``init_center``, with ``ceil(n / init_fill)`` sites, each jittered by up to
``init_jitter * init_spacing`` per axis, so no two start closer than
``init_spacing * (1 - 2 init_jitter) > r``. Sites too close to an obstacle are dropped.
``ring``: bodies evenly spaced on a circle of radius ``init_radius`` in the xy-plane with a random
phase, radius and angle jittered, and (3D) height jittered. Attitudes: uniform axis, angle uniform
in ``[0, init_attitude]`` (planar: yaw in ``[-init_attitude, init_attitude]``).
"""
from __future__ import annotations

import math

import numpy as np

from .potentials import obstacle_distances
from .so3 import random_rotations, rotation_defect

_ROTATION_TOL = 1e-6
#: largest coordinate or length accepted anywhere: keeps V_c, observations and rewards finite
WORLD_LIMIT = 1e9


def sample_poses(cfg, rng: np.random.Generator):
    """Positions (n, 3) and rotations (n, 3, 3) drawn from ``rng`` only; always valid."""
    for _ in range(100):
        p = _lattice(cfg, rng) if cfg.init == "lattice" else _ring(cfg, rng)
        R = random_rotations(rng, cfg.n_agents, cfg.init_attitude, planar=cfg.planar)
        if pose_problem(cfg, p, R) is None:
            return p, R
    raise ValueError(
        f"config: could not draw valid initial poses for init={cfg.init!r} in 100 tries "
        f"({pose_problem(cfg, p, R)}); widen init_radius / init_spacing or move the obstacles")


def _lattice(cfg, rng):
    n = cfg.n_agents
    dim = 2 if cfg.planar else 3
    a = cfg.init_spacing
    side = max(1, math.ceil((n / cfg.init_fill) ** (1.0 / dim) - 1e-9))
    while True:
        ax = (np.arange(side) - (side - 1) / 2.0) * a
        grids = np.meshgrid(*([ax] * dim), indexing="ij")
        sites = np.zeros((side**dim, 3))
        for k in range(dim):
            sites[:, k] = grids[k].ravel()
        sites += cfg.init_center
        if len(cfg.obstacles):
            gap = obstacle_distances(sites, cfg.obstacle_centres, cfg.obstacle_radii) \
                - cfg.collision_radius - a
            sites = sites[(gap > 0).all(axis=1)]
        if len(sites) >= n:
            break
        side += 1
    chosen = sites[rng.choice(len(sites), size=n, replace=False)]
    jit = rng.uniform(-1.0, 1.0, size=(n, 3)) * cfg.init_jitter * a
    if cfg.planar:
        jit[:, 2] = 0.0
    return chosen + jit


def _ring(cfg, rng):
    n = cfg.n_agents
    j = cfg.init_jitter
    ang = 2.0 * math.pi * np.arange(n) / n + rng.uniform(0.0, 2.0 * math.pi)
    ang = ang + rng.uniform(-j, j, n) * (2.0 * math.pi / n)
    rad = cfg.init_radius * (1.0 + rng.uniform(-j, j, n))
    p = np.zeros((n, 3))
    p[:, 0] = rad * np.cos(ang)
    p[:, 1] = rad * np.sin(ang)
    if not cfg.planar:
        p[:, 2] = rng.uniform(-j, j, n) * cfg.init_radius
    return p + cfg.init_center


def pose_problem(cfg, p, R):
    """``None`` if ``(p, R)`` is a valid start, else a message naming the body and the field."""
    n = cfg.n_agents
    p = np.asarray(p)
    R = np.asarray(R)
    if p.shape != (n, 3):
        return f"'positions' must have shape ({n}, 3), got {p.shape}"
    if R.shape != (n, 3, 3):
        return f"'rotations' must have shape ({n}, 3, 3), got {R.shape}"
    for name, arr in (("positions", p), ("rotations", R)):
        bad = ~(np.abs(arr.reshape(n, -1)) <= WORLD_LIMIT).all(axis=1)
        if bad.any():
            return (f"'{name}' of body_{int(np.flatnonzero(bad)[0])} must be finite, of "
                    f"magnitude <= {WORLD_LIMIT:g}")
    defect = rotation_defect(R)
    if (defect > _ROTATION_TOL).any():
        i = int(np.argmax(defect))
        return (f"'rotations' of body_{i} is not a rotation matrix (|R^T R - I|, |det R - 1| = "
                f"{defect[i]:.3g} > {_ROTATION_TOL})")
    if cfg.planar:
        # R[2, 2] = 1 too: diag(1, -1, -1) (pi about x) has a zero third row and column off the
        # diagonal but is no rotation about z
        flat = np.abs(p[:, 2]) + np.abs(R[:, 2, :2]).sum(1) + np.abs(R[:, :2, 2]).sum(1) \
            + np.abs(R[:, 2, 2] - 1.0)
        if (flat > 1e-9).any():
            i = int(np.argmax(flat))
            return (f"body_{i} is not planar: the planar variant needs z = 0 and a rotation "
                    "about z")
    r = cfg.collision_radius
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    d[np.arange(n), np.arange(n)] = np.inf
    if d.min() <= r:
        i, j = np.unravel_index(np.argmin(d), d.shape)
        return (f"body_{i} and body_{j} overlap: |p_{i} - p_{j}| = {d[i, j]:.4g} <= "
                f"collision_radius = {r}")
    if len(cfg.obstacles):
        gap = obstacle_distances(p, cfg.obstacle_centres, cfg.obstacle_radii)
        if gap.min() <= r:
            i, k = np.unravel_index(np.argmin(gap), gap.shape)
            return (f"body_{i} is inside obstacle {k} or touches it: |p_{i} - o_{k}| - rho_{k} = "
                    f"{gap[i, k]:.4g} <= collision_radius = {r}")
    return None
