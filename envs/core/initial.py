"""Initial poses: seeded sampling, and validation of given ones (SPEC 1, 4).

``lattice``: bodies on randomly chosen sites of a cubic (planar: square) lattice of spacing
``init_spacing`` around ``init_center``, the smallest cube (square) of at least
``ceil(n / init_fill)`` sites, each jittered by up to ``init_jitter * init_spacing`` per axis, so
no two start closer than ``init_spacing * (1 - 2 init_jitter) > r``. Sites too close to an
obstacle are dropped (the lattice grows until enough remain, up to ``max(SITE_LIMIT,
2 ceil(n / init_fill))`` sites).
``ring``: bodies evenly spaced on a circle of radius ``init_radius`` in the xy-plane with a random
phase, radius and angle jittered, and (3D) height jittered. Attitudes: uniform axis, angle uniform
in ``[0, init_attitude]`` (planar: yaw in ``[-init_attitude, init_attitude]``).

:func:`sample_starts` draws many envs' starts at once: one compiled call draws every env's numbers
from its own generator (:mod:`envs.core.start_draws`: what numpy's calls would give, in the order
given there), the geometry is computed for all envs with array operations, and the batch checks
them all in one compiled call.
"""
from __future__ import annotations

import math
import types

import numpy as np

from .neighbours import closest_pair
from .potentials import clear_of_obstacles, nearest_obstacle_gap, obstacle_distances
from .so3 import exp_so3, rotation_defect
from .start_draws import draw_starts

#: largest rotation defect (so3.rotation_defect) a given start may have; it is then projected
ROTATION_TOL = 1e-6
#: planar variant: largest |z| + |tilt entries of R| + |R_33 - 1| a given start may have; it is
#: then made exactly planar (:func:`planar_exact`)
PLANAR_TOL = 1e-9
#: largest coordinate or length accepted anywhere: keeps V_c, observations and rewards finite
WORLD_LIMIT = 1e9
#: most lattice sites considered (beyond twice the ``ceil(n / init_fill)`` asked for)
SITE_LIMIT = 4_000_000
#: draws of a start before a reset gives up: a start that passes start_problem but is rarely
#: valid (a ring crowded past start_always_valid, an obstacle across it) fails a seed's reset
#: with probability (1 - q)^_TRIES for a draw valid with probability q (a review found configs
#: with q near 2 %: 100 tries failed one seed in ten, which stops a vector env's training);
#: seeds that found one within 100 find the same start
_TRIES = 1000
#: without obstacles, an env whose first this many retries each had at least _HOPELESS_HITS
#: bodies in collision is given up then. There only bodies collide, and the ring's one random
#: phase moves them all together, so pairs collide through their own jitters, nearly
#: independently: about _HOPELESS_HITS / 2 colliding pairs a draw leave a draw with none about
#: exp(-32) = 1e-14 of them (the 1,000 tries took 80 s at 10,000 bodies, over 10 minutes at
#: 100,000, to fail). With obstacles the phase decides for every body at once (a ring of bodies
#: matching a ring of obstacles is valid at ~2 % of phases, each other phase hitting most
#: bodies), so every try is made.
_HOPELESS_TRIES = 20
_HOPELESS_HITS = 64


def distinct(x: float, other: float, digits: int = 4) -> str:
    """``x`` to at least ``digits`` significant digits, more where fewer would print it as
    ``other`` (an error's value beside the bound it misses: not "0.6 apart, expected 0.6")."""
    for d in range(digits, 18):
        if f"{x:.{d}g}" != f"{other:.{d}g}":
            return f"{x:.{d}g}"
    return repr(float(x))


def start_problem(cfg, sites=None):
    """``None`` if sampling can succeed for ``cfg``, else a message naming the field to change;
    decided without drawing (a ring start that passes may still rarely be valid, so that 1,000
    draws find none: the reset then says so). ``sites``:
    :func:`lattice_sites` if already computed."""
    c = float(np.abs(cfg.init_center).max())
    if cfg.init == "lattice":
        sites = lattice_sites(cfg) if sites is None else sites
        if isinstance(sites, str):
            return sites
        reach = c + float(np.abs(sites - cfg.init_center).max(initial=0.0)) \
            + cfg.init_jitter * cfg.init_spacing
        if reach > WORLD_LIMIT:
            return (f"init='lattice' with init_spacing = {cfg.init_spacing:g} puts bodies "
                    f"{distinct(reach, WORLD_LIMIT, 3)} from the origin, beyond "
                    f"{WORLD_LIMIT:g}; lower init_spacing "
                    "or raise init_fill")
    elif c + cfg.init_radius * (1.0 + cfg.init_jitter) > WORLD_LIMIT:
        return (f"init='ring' with init_radius = {cfg.init_radius:g} puts bodies beyond "
                f"{WORLD_LIMIT:g} from the origin; lower init_radius or init_center")
    else:
        return _ring_never_fits(cfg)
    return None


def _ring_never_fits(cfg):
    """A message when no ring start can be valid (SPEC 4: no two bodies within ``r``, none
    within ``r`` of an obstacle), else ``None``: the best case of :func:`start_always_valid`'s
    worst one. Neighbours' angles are at most ``(2 pi / n)(1 + 2 j)``
    apart, at radii within ``init_radius (1 +- j)`` and heights at most ``2 j init_radius``
    apart (planar: 0), so at most ``D`` apart; with collisions on, ``D <= r`` overlaps every draw.
    And if the solid annulus of every position a body may take lies within ``r`` of one
    obstacle's surface or inside it, every body does."""
    n, j, r, big = cfg.n_agents, cfg.init_jitter, cfg.collision_radius, cfg.init_radius
    margin = 1.0 + 1e-9  # float rounding of the drawn positions
    lo, hi = big * (1.0 - j), big * (1.0 + j)
    high = 0.0 if cfg.planar else j * big
    if cfg.collisions and n > 1:
        cos = math.cos(min(math.pi, 2.0 * math.pi * (1.0 + 2.0 * j) / n))
        far2 = max(2.0 * hi * hi * (1.0 - cos), lo * lo + hi * hi - 2.0 * lo * hi * cos)
        far = math.sqrt(far2 + (2.0 * high) ** 2)
        if far * margin <= r:
            sure = r / (2.0 * (1.0 - j) * math.sin(math.pi * (1.0 - 2.0 * j) / n))
            return (f"init='ring' with init_radius = {big:g} and init_jitter = {j:g} puts "
                    f"neighbouring bodies at most {distinct(far, r)} apart, never more than "
                    f"collision_radius = {r:g}: raise init_radius (every draw is valid above "
                    f"{sure:.4g})")
    if len(cfg.obstacle_radii):
        rel = cfg.obstacle_centres - np.asarray(cfg.init_center, dtype=float)
        flat = np.hypot(rel[:, 0], rel[:, 1])
        farthest = np.hypot(hi + flat, high + np.abs(rel[:, 2]))
        inside = np.flatnonzero(farthest * margin <= cfg.obstacle_radii + r)
        if inside.size:
            return (f"init='ring' with init_radius = {big:g} around init_center lies inside "
                    f"obstacle {int(inside[0])} (or within collision_radius = {r:g} of it) "
                    f"wherever a body starts: change init_radius, init_center or obstacles")
    return None


def start_always_valid(cfg) -> bool:
    """Whether every start drawn for ``cfg`` is valid (SPEC 4: no two bodies within ``r`` with
    collisions on, none within ``r`` of an obstacle), so that no draw is ever retried (the
    vector envs then keep no undo of a step for a failed auto-reset).

    A lattice start always is (sites ``init_spacing (1 - 2 init_jitter) > r`` apart, and more
    than ``r + init_spacing`` from an obstacle: the jitter moves a body by less). A ring start
    is when its worst case is: neighbours' angles at least ``(2 pi / n)(1 - 2 j)`` apart at
    radii at least ``rho = init_radius (1 - j)`` are at least ``2 rho sin(pi (1 - 2 j) / n)``
    apart, which must exceed ``r`` (with collisions on); and the solid annulus of radii
    ``init_radius (1 +- j)`` and heights within ``j init_radius`` (planar: 0) around
    ``init_center`` must stay more than ``r`` from every obstacle's surface."""
    if cfg.init == "lattice":
        return True
    n, j, r, big = cfg.n_agents, cfg.init_jitter, cfg.collision_radius, cfg.init_radius
    margin = 1.0 + 1e-9  # float rounding of the drawn positions
    if cfg.collisions and n > 1 and \
            2.0 * big * (1.0 - j) * math.sin(math.pi * (1.0 - 2.0 * j) / n) <= r * margin:
        return False
    if len(cfg.obstacle_radii):
        rel = cfg.obstacle_centres - np.asarray(cfg.init_center, dtype=float)
        flat = np.hypot(rel[:, 0], rel[:, 1])
        dr = np.maximum(0.0, np.maximum(big * (1.0 - j) - flat, flat - big * (1.0 + j)))
        dz = np.maximum(0.0, np.abs(rel[:, 2]) - (0.0 if cfg.planar else j * big))
        if (np.hypot(dr, dz) <= (cfg.obstacle_radii + r) * margin).any():
            return False
    return True


def lattice_sites(cfg):
    """The lattice's sites clear of every obstacle (k, 3), or a message naming the fields when
    fewer than ``n_agents`` remain within :data:`SITE_LIMIT` sites.

    The side is the smallest that leaves ``n_agents`` sites; sides whose whole cube lies inside
    one obstacle's exclusion ball (every corner inside it) have no site and are skipped at once,
    so an obstacle far larger than the lattice fails fast instead of growing it one site a side
    at a time."""
    n = cfg.n_agents
    dim = 2 if cfg.planar else 3
    a = cfg.init_spacing
    side = max(1, math.ceil((n / cfg.init_fill) ** (1.0 / dim) - 1e-9))
    limit = max(SITE_LIMIT, 2 * math.ceil(n / cfg.init_fill))
    K = len(cfg.obstacle_radii)
    corners = np.array(np.meshgrid(*([[-1.0, 1.0]] * dim), indexing="ij")).reshape(dim, -1).T
    while True:
        if K and dim * math.log(side) <= math.log(limit):
            half = (side - 1) / 2.0 * a
            pts = np.zeros((len(corners), 3))
            pts[:, :dim] = corners * half
            gap = obstacle_distances(pts + cfg.init_center, cfg.obstacle_centres,
                                     cfg.obstacle_radii) - cfg.collision_radius - a
            inside = (gap <= 0).all(axis=0)  # obstacles holding the whole cube
            if inside.any():
                # every side whose corners are all within rho + r + a of o_k has no clear site
                k = int(np.flatnonzero(inside)[0])
                dist = float(np.linalg.norm(cfg.init_center - cfg.obstacle_centres[k]))
                room = cfg.obstacle_radii[k] + cfg.collision_radius + a - dist
                last_inside = 1 + math.floor(2.0 * room / (a * math.sqrt(dim)) * (1 - 1e-9))
                side = max(side + 1, min(last_inside, 1 << 40))
                continue
        if dim * math.log(side) > math.log(limit):
            return (f"init='lattice': fewer than n_agents = {n} lattice sites of init_spacing = "
                    f"{a:g} around init_center clear the obstacles within {limit} sites; move "
                    "init_center away from the obstacles, shrink them, or use init='ring'")
        ax = (np.arange(side) - (side - 1) / 2.0) * a
        grids = np.meshgrid(*([ax] * dim), indexing="ij")
        sites = np.zeros((side**dim, 3))
        for k in range(dim):
            sites[:, k] = grids[k].ravel()
        sites += cfg.init_center
        if K:
            sites = sites[clear_of_obstacles(sites, cfg.obstacle_centres, cfg.obstacle_radii,
                                             float(cfg.collision_radius), float(a))]
        if len(sites) >= n:
            return sites
        side += 1


def sample_poses(cfg, rng: np.random.Generator):
    """Positions (n, 3) and rotations (n, 3, 3) drawn from ``rng`` only; always valid."""
    p, R = sample_starts(cfg, [rng])
    return p[0], R[0]


def _pose_check(cfg):
    def check(idx, P, R):
        return np.array([pose_problem(cfg, P[k], R[k]) is None for k in range(len(idx))], bool)
    return check


def sample_starts(cfg, rngs, sites=None, check=None):
    """Starts of ``len(rngs)`` envs, ``(p (m, n, 3), R (m, n, 3, 3))``, env ``e`` drawn from
    ``rngs[e]`` (the same generator may appear for several envs: it is then drawn from env after
    env, as :func:`sample_poses` would in turn). Each env is redrawn until valid, up to 1,000
    tries; ``ValueError`` naming the field to change if impossible.

    ``sites`` caches :func:`lattice_sites`. ``check(idx, P, R)`` says which candidates
    ``P[k], R[k]`` of envs ``idx[k]`` are valid: bools (True: valid; default
    :func:`pose_problem`), or each candidate's count of bodies in collision (0: valid; the
    batch senses them, one compiled call), with which an env without obstacles whose first
    :data:`_HOPELESS_TRIES` retries each had at least :data:`_HOPELESS_HITS` is given up early.
    An env's last checked candidate is its start."""
    if cfg.init == "lattice" and sites is None:
        sites = lattice_sites(cfg)
    problem = start_problem(cfg, sites)
    if problem is not None:
        raise ValueError(f"config: {problem}")
    check = _pose_check(cfg) if check is None else check
    rngs = list(rngs)
    m = len(rngs)
    n = cfg.n_agents
    P = np.empty((m, n, 3))
    Rs = np.empty((m, n, 3, 3))
    shared = len({id(g) for g in rngs}) < m
    start = 0
    while start < m:
        if shared:  # every generator's state before this batch's draws
            saved = {id(g): (g, g.bit_generator.state) for g in rngs[start:]}
        p, R = _build(cfg, draw_starts(cfg, rngs[start:], sites), sites)
        bad = start + np.flatnonzero(~_valid(check(np.arange(start, m), p, R))[0])
        # own generators: every env keeps its first try or goes on from it alone; a shared one:
        # the envs after the first failure drew too early, and are drawn again after its retries
        stop = m if not bad.size else (m if not shared else int(bad[0]))
        P[start:stop] = p[:stop - start]
        Rs[start:stop] = R[:stop - start]
        for e in (bad if not shared else bad[:1]):
            if shared:  # replay every generator to where it stood after env e's first try
                for g, state in saved.values():
                    g.bit_generator.state = state
                draw_starts(cfg, rngs[start:e + 1], sites)
            P[e], Rs[e] = _retry(cfg, rngs[e], sites, check, e)
        if not shared or not bad.size:
            break
        start = int(bad[0]) + 1
    return P, Rs


def _valid(result):
    """``(valid, hits or None)`` of a check's result (:func:`sample_starts`)."""
    result = np.asarray(result)
    if result.dtype == np.bool_:
        return result, None
    return result == 0, result


def _retry(cfg, rng, sites, check, e):
    """Tries 2 to ``_TRIES`` of env ``e`` (its first failed), drawn from ``rng``; fewer where,
    without obstacles, each of the first :data:`_HOPELESS_TRIES` had :data:`_HOPELESS_HITS`
    bodies in collision."""
    fewest = None
    early = not len(cfg.obstacle_radii)
    for attempt in range(1, _TRIES):
        p, R = _build(cfg, draw_starts(cfg, [rng], sites), sites)
        valid, hits = _valid(check(np.array([e]), p, R))
        if valid[0]:
            return p[0], R[0]
        if hits is not None and early:
            fewest = int(hits[0]) if fewest is None else min(fewest, int(hits[0]))
            if attempt == _HOPELESS_TRIES and fewest >= _HOPELESS_HITS:
                raise ValueError(_failure(cfg, p[0], R[0], attempt + 1, fewest))
    raise ValueError(_failure(cfg, p[0], R[0]))


def planar_exact(p, R):
    """Copies of a planar start (SPEC 4's planar variant: ``z = 0``, rotations about z) ``p``
    (n, 3), ``R`` (n, 3, 3) that :func:`pose_problem` accepted
    (within :data:`PLANAR_TOL` of the plane) with ``z = 0``, ``R_33 = 1`` and the tilt entries
    ``R_31, R_32, R_13, R_23`` zero: the in-plane block is then orthonormal to rounding (its
    columns' norms change by under 1e-18), and an exactly planar start keeps its bits."""
    p = np.array(p, dtype=float)
    R = np.array(R, dtype=float)
    p[..., 2] = 0.0
    R[..., 2, :2] = 0.0
    R[..., :2, 2] = 0.0
    R[..., 2, 2] = 1.0
    return p, R


def _failure(cfg, p, R, tries=_TRIES, fewest=None):
    why = pose_problem(cfg, p, R) or "a body starts in a collision"
    if fewest is not None:  # given up early
        why += (f"; each of the {tries - 1} draws after the first had at least {fewest} bodies "
                "in collision, where a valid one has none")
    if cfg.init == "ring":
        fix = ("raise init_radius (bodies must start more than collision_radius apart)"
               if "overlap" in why else
               "the ring of init_radius around init_center passes through an obstacle: change "
               "init_radius, init_center or obstacles")
    else:
        fix = "move init_center or the obstacles"
    return (f"config: could not draw valid initial poses for init={cfg.init!r} in {tries} tries "
            f"({why}); {fix}")


def _build(cfg, draws, sites):
    """Positions and rotations of every env from its draws (:func:`~envs.core.start_draws.
    draw_starts`), with array operations over envs (each element computed as for one env)."""
    chosen, unit, phase, ring, axis, angle = draws
    m, n = angle.shape
    if cfg.init == "lattice":
        a = cfg.init_spacing
        jit = unit * cfg.init_jitter * a
        if cfg.planar:
            jit[..., 2] = 0.0
        p = sites[chosen] + jit
    else:
        ang = 2.0 * math.pi * np.arange(n) / n + phase[:, None]
        ang = ang + ring[:, 0] * (2.0 * math.pi / n)
        rad = cfg.init_radius * (1.0 + ring[:, 1])
        p = np.zeros((m, n, 3))
        p[..., 0] = rad * np.cos(ang)
        p[..., 1] = rad * np.sin(ang)
        if not cfg.planar:
            p[..., 2] = ring[:, 2] * cfg.init_radius
        p = p + cfg.init_center
    return p, _rotations(cfg, axis, angle)


def _rotations(cfg, axis, angle):
    """Rotations (m, n, 3, 3) of drawn ``axis`` (m, n, 3) and ``angle`` (m, n) (planar: about
    z, ``axis`` unused)."""
    if cfg.planar:
        axis = np.zeros(angle.shape + (3,))
        axis[..., 2] = 1.0
    else:
        axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    return exp_so3(axis * angle[..., None])


def sample_rotations(cfg, rngs):
    """Rotations (m, n, 3, 3) in SO(3) (SPEC 1) of ``len(rngs)`` envs, env ``e``'s drawn from
    ``rngs[e]`` as a start's attitudes are (module docstring; a generator that appears several times is drawn
    from env after env): the rotations of a reset given its positions, which draws nothing
    else. Always valid."""
    m = len(rngs)
    n = cfg.n_agents
    axis = np.zeros((m, n, 3))
    angle = np.empty((m, n))
    for e, rng in enumerate(rngs):
        if cfg.planar:
            angle[e] = rng.uniform(-cfg.init_attitude, cfg.init_attitude, n)
        else:
            axis[e] = rng.normal(size=(n, 3))
            angle[e] = rng.uniform(0.0, cfg.init_attitude, n)
    return _rotations(cfg, axis, angle)


def rotation_problem(cfg, R):
    """:func:`pose_problem`'s message on the rotations ``R`` alone (shape, finite, in SO(3),
    about z in the planar variant), or ``None``: given rotations are checked before any
    position is drawn for them."""
    n = cfg.n_agents
    alone = types.SimpleNamespace(n_agents=n, planar=cfg.planar, collisions=False, obstacles=(),
                                  collision_radius=cfg.collision_radius)
    return pose_problem(alone, np.zeros((n, 3)), R)


def pose_problem(cfg, p, R):
    """``None`` if ``(p, R)`` is a valid start, else a message naming the body and the field.

    Bodies may overlap one another when ``collisions`` is off (an overlap is then no collision:
    the rendezvous state itself is a valid start); an obstacle always counts."""
    n = cfg.n_agents
    p = np.asarray(p)
    R = np.asarray(R)
    if p.shape != (n, 3):
        return f"'positions' must have shape ({n}, 3), got {p.shape}"
    if R.shape != (n, 3, 3):
        return f"'rotations' must have shape ({n}, 3, 3), got {R.shape}"
    for name, arr in (("positions", p), ("rotations", R)):
        flat = arr.reshape(n, -1)
        bad = ~np.isfinite(flat).all(axis=1)
        if bad.any():
            return f"'{name}' of body_{int(np.flatnonzero(bad)[0])} must be finite"
    bad = ~(np.abs(p) <= WORLD_LIMIT).all(axis=1)
    if bad.any():
        return f"'positions' of body_{int(np.flatnonzero(bad)[0])} must be of magnitude <= " \
               f"{WORLD_LIMIT:g}"
    # a rotation's entries are at most 1: bounded first, so that the defect's products cannot
    # overflow (to inf, or to NaN, which no comparison refuses)
    big = np.abs(R.reshape(n, -1)).max(axis=1)
    if (big > 2.0).any():
        i = int(np.argmax(big))
        return (f"'rotations' of body_{i} is not a rotation matrix (an entry of magnitude "
                f"{big[i]:.4g}; a rotation's are at most 1)")
    defect = rotation_defect(R)
    if not (defect <= ROTATION_TOL).all():
        i = int(np.argmax(defect))  # finite: the entries are bounded above
        # as many digits as show it above the tolerance: at 3, 1.00000025e-06 read "1e-06 > 1e-06"
        k = next((k for k in range(3, 17) if float(f"{defect[i]:.{k}g}") > ROTATION_TOL), 17)
        return (f"'rotations' of body_{i} is not a rotation matrix (|R^T R - I|, |det R - 1| = "
                f"{defect[i]:.{k}g} > {ROTATION_TOL})")
    if cfg.planar:
        # R[2, 2] = 1 too: diag(1, -1, -1) (pi about x) has a zero third row and column off the
        # diagonal but is no rotation about z
        flat = np.abs(p[:, 2]) + np.abs(R[:, 2, :2]).sum(1) + np.abs(R[:, :2, 2]).sum(1) \
            + np.abs(R[:, 2, 2] - 1.0)
        if (flat > PLANAR_TOL).any():
            i = int(np.argmax(flat))
            return (f"body_{i} is not planar: the planar variant needs z = 0 and a rotation "
                    f"about z (within {PLANAR_TOL:g}), off by {flat[i]:.3g}")
    r = cfg.collision_radius
    if cfg.collisions:
        i, j, d2 = closest_pair(np.ascontiguousarray(p, dtype=float), 2.0 * r)
        if math.sqrt(d2) <= r:
            return (f"body_{i} and body_{j} overlap: |p_{i} - p_{j}| = {math.sqrt(d2):.4g} <= "
                    f"collision_radius = {r}")
    if len(cfg.obstacles):
        g, i, k = nearest_obstacle_gap(np.ascontiguousarray(p, dtype=float),
                                       cfg.obstacle_centres, cfg.obstacle_radii)
        if g <= r:
            return (f"body_{i} is inside obstacle {k} or touches it: |p_{i} - o_{k}| - rho_{k} = "
                    f"{g:.4g} <= collision_radius = {r}")
    return None
