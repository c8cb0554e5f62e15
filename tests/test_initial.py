"""Initial pose sampling and validation of envs.core.initial (SPEC 1, 4)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from envs import SCENARIOS, make_config
from envs.core.batch import BatchSim, seeded_rng
from envs.core.initial import (
    SITE_LIMIT,
    _build,
    lattice_sites,
    pose_problem,
    sample_poses,
    sample_starts,
    start_always_valid,
)
from envs.core.so3 import exp_so3, random_rotations, rotation_angle

SEEDS = range(100)
VARIANTS = [(name, {}) for name in SCENARIOS] + [
    ("sync", dict(init="ring")),
    ("nonholonomic", dict(init="ring", init_radius=2.0, n_agents=9)),
    ("unicycle", dict(init="ring")),
    ("formation_obstacles", dict(init="lattice")),
    ("crowd", dict(n_agents=30)),
    ("sync", dict(init_center=(3.0, -2.0, 1.0), init_jitter=0.0)),
]


def independent_check(cfg, p, R):
    """SPEC 4 validity, written out: rotations, no overlap, outside obstacles, planar."""
    n = cfg.n_agents
    assert p.shape == (n, 3) and R.shape == (n, 3, 3)
    assert np.all(np.isfinite(p)) and np.all(np.isfinite(R))
    np.testing.assert_allclose(np.swapaxes(R, 1, 2) @ R, np.broadcast_to(np.eye(3), R.shape),
                               atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-14)
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)[np.triu_indices(n, 1)]
    assert d.min() > cfg.collision_radius
    if len(cfg.obstacles):
        gap = np.linalg.norm(p[:, None] - cfg.obstacle_centres[None], axis=-1) - cfg.obstacle_radii
        assert gap.min() > cfg.collision_radius
    ang = rotation_angle(R)
    assert ang.max() <= cfg.init_attitude + 1e-12
    if cfg.planar:
        np.testing.assert_array_equal(p[:, 2], 0.0)
        np.testing.assert_array_equal(R[:, 2], np.broadcast_to([0.0, 0.0, 1.0], (n, 3)))
        np.testing.assert_array_equal(R[:, :, 2], np.broadcast_to([0.0, 0.0, 1.0], (n, 3)))
    j = cfg.init_jitter
    if cfg.init == "lattice":
        # the lattice sampler's guarantee (module docstring)
        assert d.min() >= cfg.init_spacing * (1 - 2 * j) - 1e-12
    else:
        # ring of radius init_radius (1 +- jitter) about init_center, height jitter in 3D
        rel = p - cfg.init_center
        rad = np.linalg.norm(rel[:, :2], axis=1)
        assert np.all(rad >= cfg.init_radius * (1 - j) - 1e-12)
        assert np.all(rad <= cfg.init_radius * (1 + j) + 1e-12)
        assert np.all(np.abs(rel[:, 2]) <= j * cfg.init_radius + 1e-12)


@pytest.mark.parametrize("name, overrides", VARIANTS,
                         ids=[f"{n}-{'-'.join(o) or 'preset'}" for n, o in VARIANTS])
def test_sample_poses_always_valid(name, overrides):
    cfg = make_config(name, **overrides)
    for seed in SEEDS:
        p, R = sample_poses(cfg, np.random.default_rng(seed))
        assert pose_problem(cfg, p, R) is None
        independent_check(cfg, p, R)


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_same_seed_same_poses(name):
    cfg = make_config(name)
    p1, R1 = sample_poses(cfg, np.random.default_rng(123))
    p2, R2 = sample_poses(cfg, np.random.default_rng(123))
    np.testing.assert_array_equal(p1, p2)
    np.testing.assert_array_equal(R1, R2)
    p3, _ = sample_poses(cfg, np.random.default_rng(124))
    assert not np.array_equal(p1, p3)


def test_sample_poses_reports_impossible_setup():
    """issue 7 item 18: a ring too small for its bodies names the field to change: refused with
    the config when no draw can fit (neighbours never more than r apart), else when 1,000 draws
    did not (here the ring is too small for any but a rare draw)."""
    kw = dict(init="ring", n_agents=8, graph="ring", collisions=True, offsets="circle")
    with pytest.raises(ValueError, match=r"init_radius = 0.1 .*never more than collision_radius"
                                         r".*raise init_radius"):
        make_config("sync", init_radius=0.1, **kw)
    cfg = make_config("sync", init_radius=0.2, **kw)
    with pytest.raises(ValueError, match=r"could not draw valid initial poses for init='ring'.*"
                                         r"overlap.*raise init_radius"):
        sample_poses(cfg, np.random.default_rng(0))


def _counting(sim):
    """``sim`` with its sensing calls counted (one a start check)."""
    calls = []
    sense = sim._run

    def counted(*args):
        calls.append(1)
        return sense(*args)

    sim._run = counted
    return calls


def test_a_start_every_retry_of_which_hits_many_bodies_is_given_up_early():
    """Without obstacles, a ring start every draw crowds (formation_obstacles' ring of radius 5
    at 1,000 bodies: ~0.03 apart against r = 0.2) fails after 21 tries, not 1,000 (7 s here,
    minutes at 100,000 bodies), saying why, with the generator as it was."""
    from envs.core import initial

    cfg = make_config("formation_obstacles", n_agents=1000, obstacles=[])
    sim = BatchSim(cfg, 1)
    calls = _counting(sim)
    rng = seeded_rng(0)
    before = rng.bit_generator.state
    with pytest.raises(ValueError, match=r"could not draw valid initial poses for init='ring' "
                                         r"in 21 tries .*each of the 20 draws after the first had "
                                         r"at least \d+ bodies in collision, where a valid one "
                                         r"has none\).*init_radius"):
        sim.reset([rng])
    assert len(calls) == 1 + initial._HOPELESS_TRIES and rng.bit_generator.state == before


def test_a_start_with_obstacles_or_few_bodies_hit_gets_every_try():
    """Every try is made where the draws hit fewer than _HOPELESS_HITS bodies (8 bodies on a
    ring too small for any but a rare draw), and wherever there are obstacles: there the
    ring's one random phase decides for every body at once (a review's ring of 100 bodies on a
    ring of 100 obstacles was valid at ~2 % of phases: the early give-up refused 17 of 30
    seeds that 1,000 tries all solve)."""
    from envs.core import initial

    small = make_config("sync", init="ring", init_radius=0.2, n_agents=8, graph="ring",
                        collisions=True, offsets="circle")
    crowded = make_config("formation_obstacles", n_agents=100, init_radius=2.0)  # too small
    for cfg in (small, crowded):
        sim = BatchSim(cfg, 1)
        calls = _counting(sim)
        with pytest.raises(ValueError, match=r"in 1000 tries"):
            sim.reset([seeded_rng(0)])
        assert len(calls) == initial._TRIES
    n, rho = 100, 20.0  # the review's case: bodies matching obstacles, ~3 % of phases valid
    ang = 2 * np.pi * (np.arange(n) + 0.5) / n
    obst = np.c_[rho * np.cos(ang), rho * np.sin(ang), np.zeros(n), np.full(n, 0.41)]
    cfg = make_config("crowd", n_agents=n, init="ring", init_radius=rho, init_jitter=0.0,
                      obstacles=obst.tolist())
    sim = BatchSim(cfg, 1)
    calls = _counting(sim)
    tries = []
    for seed in range(10):
        calls.clear()
        sim.reset([seeded_rng(seed)])  # found, by most seeds after more than 21 tries
        tries.append(len(calls))
    assert sum(t > 1 + initial._HOPELESS_TRIES for t in tries) >= 5, tries


@pytest.fixture(scope="module")
def valid():
    cfg = make_config("formation_obstacles")
    p, R = sample_poses(cfg, np.random.default_rng(7))
    return cfg, p, R


def test_pose_problem_accepts_valid(valid):
    cfg, p, R = valid
    assert pose_problem(cfg, p, R) is None
    assert pose_problem(cfg, p.tolist(), R.tolist()) is None


def test_pose_problem_overlap(valid):
    cfg, p, R = valid
    q = p.copy()
    q[4] = q[1] + [0.0, cfg.collision_radius * 0.99, 0.0]
    msg = pose_problem(cfg, q, R)
    assert msg is not None and "body_1 and body_4 overlap" in msg
    assert "collision_radius = 0.2" in msg
    # exactly at r counts as a collision (SPEC 4: |p_i - p_j| <= r)
    q[4] = q[1] + [cfg.collision_radius, 0.0, 0.0]
    assert "overlap" in pose_problem(cfg, q, R)


def test_pose_problem_inside_obstacle(valid):
    cfg, p, R = valid
    q = p.copy()
    q[3] = cfg.obstacle_centres[2] + [0.0, 0.0, cfg.obstacle_radii[2] + 0.5 * cfg.collision_radius]
    msg = pose_problem(cfg, q, R)
    assert msg is not None and "body_3 is inside obstacle 2" in msg
    q[3] = cfg.obstacle_centres[2]
    assert "body_3 is inside obstacle 2" in pose_problem(cfg, q, R)


def test_pose_problem_not_a_rotation(valid):
    cfg, p, R = valid
    for bad in (R[2] * 1.01, R[2] @ np.diag([1.0, 1.0, -1.0]), R[2] + 1e-4):
        S = R.copy()
        S[2] = bad
        msg = pose_problem(cfg, p, S)
        assert msg is not None and "'rotations' of body_2 is not a rotation matrix" in msg
    # rounding-level defects are accepted
    S = R.copy()
    S[2] = R[2] + 1e-12
    assert pose_problem(cfg, p, S) is None


@pytest.mark.parametrize("field, body", [("positions", 5), ("rotations", 0)])
@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_pose_problem_non_finite(valid, field, body, value):
    cfg, p, R = valid
    p, R = p.copy(), R.copy()
    if field == "positions":
        p[body, 1] = value
    else:
        R[body, 2, 0] = value
    assert pose_problem(cfg, p, R).startswith(f"'{field}' of body_{body} must be finite")


def test_pose_problem_wrong_shape(valid):
    cfg, p, R = valid
    n = cfg.n_agents
    assert pose_problem(cfg, p[:-1], R) == f"'positions' must have shape ({n}, 3), got ({n - 1}, 3)"
    assert "'positions' must have shape" in pose_problem(cfg, p[:, :2], R)
    assert pose_problem(cfg, p, R[:, :2]) == \
        f"'rotations' must have shape ({n}, 3, 3), got ({n}, 2, 3)"
    assert "'rotations' must have shape" in pose_problem(cfg, p, R[0])


def test_pose_problem_non_planar():
    cfg = make_config("unicycle")
    p, R = sample_poses(cfg, np.random.default_rng(3))
    assert pose_problem(cfg, p, R) is None
    q = p.copy()
    q[2, 2] = 1e-3
    assert "body_2 is not planar" in pose_problem(cfg, q, R)
    for tilt in (exp_so3(np.array([0.1, 0.0, 0.0])),  # tilted about x
                 np.diag([1.0, -1.0, -1.0]),  # pi about x: zero third row/column off-diagonal
                 exp_so3(np.array([0.0, np.pi, 0.0])) @ exp_so3(np.array([0.0, 0.0, 0.4]))):
        S = R.copy()
        S[4] = tilt
        msg = pose_problem(cfg, p, S)
        assert msg is not None and "body_4 is not planar" in msg and "rotation about z" in msg
    # a yaw-only rotation is fine
    S = R.copy()
    S[4] = exp_so3(np.array([0.0, 0.0, 2.9]))
    assert pose_problem(cfg, p, S) is None
    # the same tilted pose is fine in 3D
    cfg3 = make_config("nonholonomic")
    p3, R3 = sample_poses(cfg3, np.random.default_rng(3))
    R3[4] = np.diag([1.0, -1.0, -1.0])
    assert pose_problem(cfg3, p3, R3) is None


# ---------------------------------------------------------------- batched sampling (issue 8)


def _reference_start(cfg, rng):
    """The per-env sampler the batched one replaced (one try), kept as its reference."""
    n = cfg.n_agents
    if cfg.init == "lattice":
        sites = lattice_sites(cfg)
        a = cfg.init_spacing
        chosen = sites[rng.choice(len(sites), size=n, replace=False)]
        jit = rng.uniform(-1.0, 1.0, size=(n, 3)) * cfg.init_jitter * a
        if cfg.planar:
            jit[:, 2] = 0.0
        p = chosen + jit
    else:
        j = cfg.init_jitter
        ang = 2.0 * np.pi * np.arange(n) / n + rng.uniform(0.0, 2.0 * np.pi)
        ang = ang + rng.uniform(-j, j, n) * (2.0 * np.pi / n)
        rad = cfg.init_radius * (1.0 + rng.uniform(-j, j, n))
        p = np.zeros((n, 3))
        p[:, 0] = rad * np.cos(ang)
        p[:, 1] = rad * np.sin(ang)
        if not cfg.planar:
            p[:, 2] = rng.uniform(-j, j, n) * cfg.init_radius
        p = p + cfg.init_center
    return p, random_rotations(rng, n, cfg.init_attitude, planar=cfg.planar)


def _reference_poses(cfg, rng):
    for _ in range(100):
        p, R = _reference_start(cfg, rng)
        if pose_problem(cfg, p, R) is None:
            return p, R
    raise AssertionError("no valid start")


# a ring on which about a third of first tries overlap: exercises the redraws
RETRYING = dict(init="ring", init_radius=0.3, init_jitter=0.3, n_agents=6, graph="ring",
                collisions=True, offsets="circle")


@pytest.mark.parametrize("name, overrides", VARIANTS + [("sync", RETRYING)],
                         ids=[f"{n}-{'-'.join(o) or 'preset'}" for n, o in VARIANTS] + ["retry"])
def test_batched_starts_equal_the_per_env_sampler(name, overrides):
    """Env e of a batch gets bit for bit the start the per-env sampler draws from the same
    generator, whether each env has its own generator or all share one (drawn in turn)."""
    cfg = make_config(name, **overrides)
    seeds = list(range(40))
    P, R = sample_starts(cfg, [np.random.default_rng(s) for s in seeds])
    for e, s in enumerate(seeds):
        p_ref, R_ref = _reference_poses(cfg, np.random.default_rng(s))
        assert np.array_equal(P[e], p_ref) and np.array_equal(R[e], R_ref), f"seed {s}"
    shared = np.random.default_rng(7)
    P, R = sample_starts(cfg, [shared] * len(seeds))
    ref = np.random.default_rng(7)
    for e in range(len(seeds)):
        p_ref, R_ref = _reference_poses(cfg, ref)
        assert np.array_equal(P[e], p_ref) and np.array_equal(R[e], R_ref), f"env {e}"
    assert shared.random() == ref.random()  # the generator ends where the per-env loop leaves it
    # two generators shared among the envs, interleaved: each is drawn from in env order
    a, b = np.random.default_rng(1), np.random.default_rng(2)
    mix = [a, b, a, a, b, b, a, b] * 3
    P, R = sample_starts(cfg, mix)
    refs = {id(a): np.random.default_rng(1), id(b): np.random.default_rng(2)}
    for e, g in enumerate(mix):
        p_ref, R_ref = _reference_poses(cfg, refs[id(g)])
        assert np.array_equal(P[e], p_ref) and np.array_equal(R[e], R_ref), f"mixed env {e}"


def test_batch_reset_senses_what_it_validated():
    """The batch checks candidates by sensing them: its state equals a reset from given poses."""
    cfg = make_config("sync", **RETRYING)
    sim = BatchSim(cfg, 16)
    sim.reset([seeded_rng(s) for s in range(16)])
    for e in range(16):
        ref = BatchSim(cfg, 1)
        ref.reset(positions=sim.p[e], rotations=sim.R[e])
        for name in ("obs", "V", "clearance", "hit", "e_p", "e_R"):
            assert np.array_equal(getattr(ref, name)[0], getattr(sim, name)[e]), name
    assert not sim.hit.any()


# ---------------------------------------------------------------- issue 7 items 14, 18, 19


def test_an_obstacle_swallowing_the_lattice_fails_fast_naming_the_fields():
    """Item 14: the lattice no longer grows one site a side through a huge obstacle; it jumps
    past sides that hold no clear site and stops at SITE_LIMIT sites."""
    with pytest.raises(ValueError, match="fewer than n_agents = 4 lattice sites"):
        make_config("sync", obstacles=[(0.0, 0.0, 0.0, 1e4)])  # refused where it is built
    # a Config made without build_config (no validation) fails fast where BatchSim is built
    cfg = dataclasses.replace(make_config("sync"), obstacles=np.array([[0.0, 0.0, 0.0, 1e4]]))
    msg = lattice_sites(cfg)
    assert isinstance(msg, str) and "init_center" in msg and "obstacles" in msg
    assert f"within {SITE_LIMIT} sites" in msg
    with pytest.raises(ValueError, match="fewer than n_agents = 4 lattice sites"):
        BatchSim(cfg, 1)  # validated where the simulation is built
    # radius 100 took 6.7 s to grow into; now the first sides past the ball are tried at once
    cfg = make_config("sync", obstacles=[(0.0, 0.0, 0.0, 100.0)])
    p, R = sample_poses(cfg, np.random.default_rng(0))
    assert pose_problem(cfg, p, R) is None


@pytest.mark.parametrize("overrides, words", [
    (dict(init_spacing=1e9), ["init='lattice'", "init_spacing"]),
    (dict(init="ring", init_radius=9e8, init_center=(5e8, 0, 0)), ["init='ring'", "init_radius"]),
    (dict(init="ring", init_radius=2.6, init_jitter=0.0,
          obstacles=[(2.6 * np.cos(a), 2.6 * np.sin(a), 0.0, 0.5)
                     for a in np.linspace(0, 2 * np.pi, 40)]),
     ["passes through an obstacle", "init_radius", "obstacles"]),
])
def test_configs_on_which_every_reset_fails_say_which_field_to_change(overrides, words):
    """Item 18: a start that cannot be drawn names the field, before drawing where decidable;
    the batch and the generator keep their states."""
    try:
        cfg = make_config("sync", **overrides)
    except ValueError as err:  # decidable without drawing: refused where the config is built
        assert all(w in str(err) for w in words), str(err)
        return
    sim = BatchSim(cfg, 2)
    before = sim.p.copy()
    rng = seeded_rng(0)
    drawn = rng.bit_generator.state
    with pytest.raises(ValueError) as err:
        sim.reset(rng)
    for w in words:
        assert w in str(err.value)
    assert np.array_equal(sim.p, before)
    assert rng.bit_generator.state == drawn  # nothing drawn either


def test_overlapping_starts_are_allowed_when_collisions_are_off():
    """Item 19: with collisions off an overlap is no collision, so the rendezvous state itself is
    a valid start; with collisions on it is refused."""
    off = make_config("sync")
    assert not off.collisions
    p = np.zeros((4, 3))
    R = np.tile(np.eye(3), (4, 1, 1))
    assert pose_problem(off, p, R) is None
    sim = BatchSim(off, 1)
    sim.reset(positions=p, rotations=R)
    assert sim.e_p[0] == 0.0 and sim.e_R[0] == 0.0 and not sim.hit.any()
    on = make_config("sync", collisions=True, offsets="circle")
    assert "overlap" in pose_problem(on, p, R)
    # an obstacle still counts when collisions are off
    obst = make_config("sync", obstacles=[(0.0, 0.0, 0.0, 0.5)])
    assert "inside obstacle 0" in pose_problem(obst, p, R)


def _ring_bound(n, radius, j):
    return 2.0 * radius * (1.0 - j) * np.sin(np.pi * (1.0 - 2.0 * j) / n)


@pytest.mark.parametrize("n, radius, j, planar", [(2, 1.0, 0.3, False), (5, 2.0, 0.1, True),
                                                  (8, 1.0, 0.3, False), (40, 7.0, 0.45, False)])
def test_the_ring_bound_of_start_always_valid_is_its_worst_case(n, radius, j, planar):
    """The ring's closest possible pair (two neighbours jittered towards each other, both at the
    smallest radius, at one height) is exactly the bound, and ``start_always_valid`` holds just
    below a collision radius of that distance and fails just above it."""
    m = 1
    ring = np.zeros((m, 3, n))
    ring[0, 0, 0], ring[0, 0, 1] = j, -j  # body 0 forward, body 1 back: closest
    ring[0, 1] = -j
    ring[0, 2] = 0.3 * j
    draws = (None, None, np.array([0.4]), ring, np.ones((m, n, 3)), np.zeros((m, n)))
    base = make_config("unicycle" if planar else "sync", n_agents=n, graph="ring", init="ring",
                       init_radius=radius, init_jitter=j, collisions=True, offsets="circle",
                       collision_radius=0.01, avoidance_radius=0.02)
    assert base.planar is planar
    p, _ = _build(base, draws, None)
    d = np.linalg.norm(p[0, 0] - p[0, 1])
    bound = _ring_bound(n, radius, j)
    assert d == pytest.approx(bound, rel=1e-12)
    for r, ok in ((bound * 0.999, True), (bound * 1.001, False)):
        cfg = dataclasses.replace(base, collision_radius=r, avoidance_radius=2 * r)
        assert start_always_valid(cfg) is ok
        assert (pose_problem(cfg, p[0], np.tile(np.eye(3), (n, 1, 1))) is None) is ok


@pytest.mark.parametrize("where", ["outside", "inside", "above"])
def test_the_obstacle_bound_of_start_always_valid_is_the_annulus_distance(where):
    """An obstacle whose surface is just more (less) than r from the ring's solid annulus of
    radii ``R (1 +- j)`` and heights ``+- j R`` passes (fails)."""
    radius, j, r, rho = 3.0, 0.2, 0.1, 0.5
    gap = rho + r
    centre = {"outside": (radius * (1 + j) + gap, 0.0, 0.0),
              "inside": (radius * (1 - j) - gap, 0.0, 0.0),
              "above": (radius, 0.0, j * radius + gap)}[where]
    direction = np.array({"outside": (1, 0, 0), "inside": (-1, 0, 0), "above": (0, 0, 1)}[where],
                         float)
    for shift, ok in ((1e-6, True), (-1e-6, False)):
        c = np.array(centre) + shift * direction
        cfg = make_config("sync", n_agents=5, graph="ring", init="ring", init_radius=radius,
                          init_jitter=j,
                          collision_radius=r, avoidance_radius=2 * r,
                          obstacles=[(*c.tolist(), rho)])
        assert start_always_valid(cfg) is ok


def test_starts_of_a_config_that_is_always_valid_are_never_retried():
    """Where ``start_always_valid`` holds by a hair, 4,000 drawn starts all pass their first
    check (no retry), and where it fails by a hair some are retried: the bound is sufficient and
    near-tight."""
    n, radius, j = 6, 1.0, 0.45
    bound = _ring_bound(n, radius, j)
    checks = []
    for r, always in ((bound * 0.99, True), (bound * 3.0, False)):
        cfg = make_config("sync", n_agents=n, graph="ring", init="ring", init_radius=radius,
                          init_jitter=j, collisions=True, offsets="circle", formation_spacing=2.0,
                          collision_radius=r, avoidance_radius=2 * r)
        assert start_always_valid(cfg) is always
        calls = []

        def check(idx, P, R, cfg=cfg, calls=calls):
            calls.append(len(idx))
            return np.array([pose_problem(cfg, P[k], R[k]) is None for k in range(len(idx))])

        try:
            sample_starts(cfg, [seeded_rng(s) for s in range(4000)], check=check)
        except ValueError:
            pass  # some env found no start at all: it was retried
        checks.append(calls)
    assert checks[0] == [4000]
    assert len(checks[1]) > 1


def _extreme_draws(cfg, angle_j, radius_j, height_j, phase=0.0):
    """The draws of one ring start (envs.core.start_draws's order) with body ``k``'s angle,
    radius and height jitters ``angle_j[k]``, ... (missing bodies 0), for :func:`_build`."""
    n = cfg.n_agents
    ring = np.zeros((1, 3, n))
    for row, vals in enumerate((angle_j, radius_j, height_j)):
        ring[0, row, :len(vals)] = vals
    return (np.zeros((1, n), np.int64), np.zeros((1, n, 3)), np.array([phase]), ring,
            np.ones((1, n, 3)), np.zeros((1, n)))


def test_the_never_fitting_ring_certificate_is_the_worst_case_draw():
    """envs.core.initial's "never" certificate for ring starts is exact where it must be sound:
    built through _build from the extreme draws (neighbours' angle jitters -j and +j, or the
    gap of half a turn, radii at either end, heights -j and +j; a body on the far side of the ring from an obstacle, at the
    largest radius and height away from it), the farthest neighbours (or the farthest body
    from the obstacle) are within r (of its reach) exactly when the config is refused. On 300
    random configs: crowded rings with collisions, and spheres near a ring without."""
    from envs.core.initial import _ring_never_fits

    rng = np.random.default_rng(2026)
    refused = kept = 0
    for t in range(300):
        j = float(rng.uniform(0.0, 0.49))
        planar = bool(t % 3 == 0)
        hz = 0.0 if planar else j
        if t % 2:  # crowded rings, collisions on
            n = int(rng.integers(2, 30))
            base = make_config("unicycle", n_agents=n, collisions=True, offsets="circle",
                               formation_spacing=0.8, init="ring", init_radius=50.0,
                               init_jitter=j) if planar else \
                make_config("formation_obstacles", n_agents=n, init_radius=50.0, init_jitter=j,
                            obstacles=[])
            r = base.collision_radius
            cfg = dataclasses.replace(base, init_radius=float(rng.uniform(0.005, 0.6)) * n * r)
            d = min(2.0 * j, n / 2.0 - 1.0)  # the widest gap, at most half a turn
            far = max(np.linalg.norm(np.subtract(*_build(cfg, _extreme_draws(
                cfg, [-d / 2, d / 2], [a, b], [-hz, hz]), None)[0][0, :2]))
                for a in (-j, j) for b in (-j, j))
            limit = r
        else:  # one sphere near the ring, collisions off
            base = make_config("formation_obstacles", init_radius=float(rng.uniform(1, 6)),
                               init_jitter=j, obstacles=[(50.0, 50.0, 50.0, 1.0)],
                               collisions=False)
            o = rng.normal(size=3) * 2
            o[2] = 0.0 if planar else o[2]
            cfg = dataclasses.replace(base, obstacles=np.array([[*o, float(rng.uniform(1, 12))]]))
            if planar:
                cfg = dataclasses.replace(cfg, planar=True)
            rel = o - np.asarray(cfg.init_center)
            away = math.atan2(-rel[1], -rel[0])  # body 0 opposite the obstacle
            p = _build(cfg, _extreme_draws(cfg, [0.0], [j], [-hz * np.sign(rel[2] or 1.0)],
                                           phase=away), None)[0][0, 0]
            far = np.linalg.norm(p - o)
            limit = cfg.obstacle_radii[0] + cfg.collision_radius
        never = _ring_never_fits(cfg) is not None
        if abs(far - limit) > 1e-7 * limit:  # (at the boundary either answer is right)
            assert never == (far <= limit), (t, cfg.n_agents, j, far, limit)
        refused += never
        kept += not never
    assert refused >= 40 and kept >= 40


def test_lattice_sites_clear_of_obstacles_are_those_numpy_keeps():
    """The sites are filtered against the obstacles by a compiled loop (numpy's sites x
    obstacles x 3 array took 5.3 GB at 100,000 bodies and 2,000 obstacles, and ~13 s): it keeps
    the sites numpy's formula keeps, a site exactly at the margin left out in both."""
    from envs.core.potentials import clear_of_obstacles, obstacle_distances

    rng = np.random.default_rng(3)
    obst = np.c_[rng.uniform(-6, 6, (40, 3)), rng.uniform(0.2, 1.5, 40)]
    cfg = make_config("crowd", n_agents=300, obstacles=obst.tolist())
    whole = lattice_sites(cfg)
    free = lattice_sites(make_config("crowd", n_agents=300))
    assert len(whole) >= 300 and not (len(whole) == len(free) and np.array_equal(whole, free))
    r, a = cfg.collision_radius, cfg.init_spacing
    gap = obstacle_distances(whole, cfg.obstacle_centres, cfg.obstacle_radii)
    assert (gap - r - a > 0).all()
    pts = np.r_[rng.uniform(-8, 8, (5000, 3)), [[0.0, 0.0, 0.0]]]
    cen, rad = np.array([[1.75, 0.0, 0.0]]), np.array([0.5])  # the last point: gap - r - a == 0
    for c, rr, rn, an in ((cfg.obstacle_centres, cfg.obstacle_radii, r, a), (cen, rad, 0.25, 1.0)):
        expect = (obstacle_distances(pts, c, rr) - rn - an > 0).all(axis=1)
        assert np.array_equal(clear_of_obstacles(pts, c, rr, rn, an), expect)
    assert not clear_of_obstacles(pts, cen, rad, 0.25, 1.0)[-1]


def test_a_given_start_is_checked_against_obstacles_naming_the_body_numpy_names():
    """pose_problem (given positions, given rotations, a failed draw's message) finds the
    smallest body-obstacle gap by a compiled loop (numpy's n x K x 3 array took 12.5 GB at
    100,000 bodies and 2,000 obstacles): the gap bit for bit, and the body and obstacle of
    numpy's argmin, the first of equal minima included."""
    from envs.core.initial import pose_problem
    from envs.core.potentials import nearest_obstacle_gap, obstacle_distances

    rng = np.random.default_rng(11)
    obst = np.c_[rng.uniform(-8, 8, (30, 3)), rng.uniform(0.2, 1.0, 30)]
    cfg = make_config("sync", n_agents=50, graph="ring", obstacles=obst.tolist())
    R = np.broadcast_to(np.eye(3), (50, 3, 3))
    starts = [rng.uniform(-9, 9, (50, 3)) for _ in range(40)]
    tie = starts[0].copy()  # bodies 7 and 31 the same gap inside obstacle 4: body 7 is named
    tie[[7, 31]] = obst[4, :3] + [0.0, 0.0, 0.1]
    starts.append(tie)
    for p in starts:
        gap = obstacle_distances(p, cfg.obstacle_centres, cfg.obstacle_radii)
        i, k = np.unravel_index(np.argmin(gap), gap.shape)
        assert nearest_obstacle_gap(p, cfg.obstacle_centres, cfg.obstacle_radii) == \
            (gap[i, k], i, k)
    problems = [pose_problem(cfg, p, R) for p in starts]
    assert sum(w is None for w in problems) >= 1 and sum(w is not None for w in problems) >= 5
    assert problems[-1].startswith("body_7 is inside obstacle 4")


def test_a_given_start_exactly_r_from_an_obstacle_surface_is_refused():
    """SPEC 4: body ``i`` collides with obstacle ``k`` at ``|p_i - o_k| - rho_k <= r``, so a start
    with a body exactly r from a surface (rho = 0.5 at the origin, r = 0.25, body at 0.75 on an
    axis: exact) is refused naming the body, by pose_problem and by a reset with the positions,
    as bodies exactly r apart are (test_pose_problem_overlap); 2^-20 farther it is accepted."""
    cfg = make_config("sync", obstacles=[(0.0, 0.0, 0.0, 0.5)], collision_radius=0.25,
                      avoidance_radius=0.5)
    R = np.tile(np.eye(3), (4, 1, 1))
    p = np.array([[5.0, 0.0, 0.0], [0.0, 5.0, 0.0], [0.0, -0.75, 0.0], [0.0, 0.0, 5.0]])
    msg = pose_problem(cfg, p, R)
    assert msg is not None and "body_2 is inside obstacle 0 or touches it" in msg
    assert "= 0.25 <= collision_radius = 0.25" in msg
    sim = BatchSim(cfg, 1)
    with pytest.raises(ValueError, match="reset options: body_2 is inside obstacle 0"):
        sim.reset(positions=p, rotations=R)
    p[2, 1] = -0.75 - 2.0 ** -20
    assert pose_problem(cfg, p, R) is None
    sim.reset(positions=p, rotations=R)
    assert not sim.hit.any()


def test_lattice_sites_are_searched_once_per_config_and_kept_read_only(monkeypatch):
    """build_config keeps its search's sites on the config for BatchSim (each search took 0.7 s
    at 100,000 bodies and 2,000 obstacles); they are lattice_sites' own, read-only, and travel
    with pickled and deep-copied configs."""
    import copy
    import pickle

    import envs.core.batch as batch

    rng = np.random.default_rng(4)
    obst = np.c_[rng.uniform(-6, 6, (20, 3)), rng.uniform(0.2, 1.0, 20)]
    cfg = make_config("crowd", n_agents=200, obstacles=obst.tolist())
    kept = cfg._lattice_sites
    assert np.array_equal(kept, lattice_sites(cfg)) and not kept.flags.writeable

    def searched_again(_cfg):
        raise AssertionError("BatchSim searched the lattice's sites again")

    monkeypatch.setattr(batch, "lattice_sites", searched_again)
    for c in (cfg, pickle.loads(pickle.dumps(cfg)), copy.deepcopy(cfg)):
        assert not c._lattice_sites.flags.writeable
        sim = BatchSim(c, 2)
        sim.reset(seeded_rng(1))
        assert np.array_equal(sim._sites, kept)
    assert make_config("sync", init="ring")._lattice_sites is None
