"""Initial pose sampling and validation of envs.core.initial (SPEC 1, 4)."""
from __future__ import annotations

import numpy as np
import pytest

from envs import SCENARIOS, make_config
from envs.core.initial import pose_problem, sample_poses
from envs.core.so3 import exp_so3, rotation_angle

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
    cfg = make_config("sync", init="ring", init_radius=0.1, n_agents=8, graph="ring")
    with pytest.raises(ValueError, match=r"could not draw valid initial poses for init='ring'.*"
                                         r"overlap"):
        sample_poses(cfg, np.random.default_rng(0))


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
