"""What a body senses (envs/core/sensing.py, layout in envs/core/layout.py): every observation field,
the share V_i, the clearance and the collision flags equal their SPEC 4 and 6 definitions computed
densely in numpy from the poses, on the all-pairs path and on the cell grid."""
import math

import numpy as np
import pytest

from envs import ObservationLayout, make_config
from envs.core.neighbours import GRID_MIN_BODIES
from envs.core.potentials import closest_obstacle_points, obstacle_distances, potential_shares
from envs.core.sensing import _k_nearest, sense_env
from envs.core.so3 import random_rotations


def sense(cfg, p, R, force_grid=False):
    """``sense_env`` on poses ``p`` (n, 3), ``R`` (n, 3, 3): ``(obs, V, clearance, hit)``."""
    n = cfg.n_agents
    layout = ObservationLayout(cfg.graph.max_degree, cfg.n_nearby, cfg.n_obstacle_slots)
    indptr, nbr, wts = cfg.graph.csr()
    obs = np.full((n, layout.size), np.nan, dtype=np.float32)  # every entry must be written
    V, clear, hit = np.zeros(n), np.zeros(n), np.zeros(n, dtype=np.bool_)
    sense_env(np.ascontiguousarray(p, dtype=float), np.ascontiguousarray(R, dtype=float),
              cfg.offsets, indptr, nbr, wts, np.ascontiguousarray(cfg.obstacle_centres),
              np.ascontiguousarray(cfg.obstacle_radii), cfg.v_c, cfg.w_c, cfg.collision_radius,
              cfg.avoidance_radius, cfg.sensing_radius, cfg.c_att, cfg.u_cap, cfg.collisions,
              cfg.n_nearby, cfg.n_obstacle_slots, cfg.graph.max_degree, obs, V, clear, hit,
              force_grid)
    return obs, V, clear, hit


def reference(cfg, p, R):
    """The same four outputs from the definitions (float64 observations)."""
    n = cfg.n_agents
    layout = ObservationLayout(cfg.graph.max_degree, cfg.n_nearby, cfg.n_obstacle_slots)
    obs = np.zeros((n, layout.size))

    def put(i, block, slot, field, value):
        b = layout.block(block)
        start = b.offset + slot * b.width + b.field_offset(field)
        value = np.atleast_1d(value)
        obs[i, start:start + value.size] = value

    W = cfg.graph.weights
    z = p + cfg.offsets
    r, S = cfg.collision_radius, cfg.sensing_radius
    centres, radii = cfg.obstacle_centres, cfg.obstacle_radii
    ds = obstacle_distances(p, centres, radii)  # (n, K) signed surface distances
    pt = closest_obstacle_points(p, centres, radii)  # (n, K, 3)
    clear = np.full(n, S - r)
    hit = np.zeros(n, dtype=bool)
    for i in range(n):
        Rt = R[i].T
        put(i, "reference", 0, "v_c", Rt @ cfg.v_c)
        put(i, "reference", 0, "w_c", cfg.w_c)
        for s, j in enumerate(np.flatnonzero(W[i] > 0)):  # slots in increasing j (layout.py)
            put(i, "neighbours", s, "offset", Rt @ (z[j] - z[i]))
            put(i, "neighbours", s, "attitude", (Rt @ R[j]).ravel())
            put(i, "neighbours", s, "weight", W[i, j])
            put(i, "neighbours", s, "mask", 1.0)
        d = np.linalg.norm(p - p[i], axis=1)
        near = sorted((float(np.sum((p[j] - p[i]) ** 2)), j) for j in range(n)
                      if j != i and d[j] < S)  # nearest first, ties by index
        for s, (_, j) in enumerate(near[:cfg.n_nearby]):
            put(i, "nearby", s, "position", Rt @ (p[j] - p[i]))
            put(i, "nearby", s, "mask", 1.0)
        surf = sorted((ds[i, k], k) for k in range(len(radii)) if ds[i, k] < S)
        for s, (_, k) in enumerate(surf[:cfg.n_obstacle_slots]):
            put(i, "obstacles", s, "point", Rt @ (pt[i, k] - p[i]))
            put(i, "obstacles", s, "mask", 1.0)
        others = np.delete(d, i)
        bodies = others - r if cfg.collisions else []  # bodies that may coincide do not count
        clear[i] = min([S - r, *bodies, *(ds[i] - r)])
        hit[i] = (cfg.collisions and bool(np.any(others <= r))) or bool(np.any(ds[i] <= r))
    V = potential_shares(p, R, cfg.offsets, W, r=r, R_avoid=cfg.avoidance_radius,
                         centres=centres, radii=radii, c_att=cfg.c_att,
                         collisions=cfg.collisions, u_cap=cfg.u_cap)
    return obs, V, clear, hit


def assert_matches(cfg, p, R, force_grid=False):
    obs, V, clear, hit = sense(cfg, p, R, force_grid)
    ref_obs, ref_V, ref_clear, ref_hit = reference(cfg, p, R)
    layout = ObservationLayout(cfg.graph.max_degree, cfg.n_nearby, cfg.n_obstacle_slots)
    scale = 1.0 + float(np.abs(ref_obs).max())
    for b in layout.blocks:
        for field, _ in b.fields:
            np.testing.assert_allclose(layout.get(obs, b.name, field),
                                       layout.get(ref_obs, b.name, field), rtol=1e-6,
                                       atol=1e-6 * scale, err_msg=f"{b.name}.{field}")
    np.testing.assert_allclose(V, ref_V, rtol=1e-9, atol=1e-12, err_msg="V_i")
    np.testing.assert_allclose(clear, ref_clear, rtol=0, atol=1e-12, err_msg="clearance")
    assert np.array_equal(hit, ref_hit), "collision flags"
    return obs, V, clear, hit


def random_poses(cfg, rng, box, max_angle=math.pi):
    n = cfg.n_agents
    p = rng.uniform(-box, box, (n, 3))
    if cfg.planar:
        p[:, 2] = 0.0
    return p, random_rotations(rng, n, max_angle, planar=cfg.planar)


CASES = [
    # (scenario, overrides, half-width of the box the bodies are drawn in)
    ("crowd", {"n_agents": 20}, 1.0),  # all pairs, dense: collisions and capped U
    ("crowd", {"n_agents": GRID_MIN_BODIES + 32}, 1.6),  # the grid
    ("crowd", {"n_agents": 150, "n_nearby": 10, "sensing_radius": 1.5}, 3.0),
    ("formation_obstacles", {}, 3.0),  # obstacles, bodies near and inside them
    ("formation_obstacles", {"n_agents": 60, "n_obstacle_slots": 2, "init_radius": 6.0}, 3.5),
    ("unicycle", {"n_agents": 12, "collisions": True, "offsets": "circle"}, 1.0),  # planar
    ("sync", {"v_c": (0.3, -0.2, 0.5), "w_c": (0.1, 0.0, -0.4)}, 1.0),  # directed graph, no U
    ("nonholonomic", {"n_nearby": 0}, 1.0),  # no nearby slots
]


@pytest.mark.parametrize("scenario,overrides,box", CASES,
                         ids=[f"{c[0]}-{c[1]}" for c in CASES])
def test_observations_V_clearance_and_hits_match_their_definitions(scenario, overrides, box):
    cfg = make_config(scenario, **overrides)
    rng = np.random.default_rng(len(CASES) + cfg.n_agents)
    for _ in range(3):
        p, R = random_poses(cfg, rng, box)
        assert_matches(cfg, p, R)


@pytest.mark.parametrize("n", [20, GRID_MIN_BODIES + 32])
def test_without_nearby_slots_the_clearance_still_sees_the_nearest_body(n):
    """No nearby slots, collisions on (all pairs and grid): the clearance comes from its own
    pass over the candidates, and matches its definition as every other output does."""
    cfg = make_config("crowd", n_agents=n, n_nearby=0)
    rng = np.random.default_rng(n)
    for _ in range(3):
        p, R = random_poses(cfg, rng, 1.0 if n < GRID_MIN_BODIES else 1.6)
        assert_matches(cfg, p, R)


def test_cases_exercise_collisions_obstacles_and_empty_slots():
    """The random poses above are not vacuous: hits, capped U and empty slots all occur."""
    cfg = make_config("formation_obstacles", n_agents=60, n_obstacle_slots=2, init_radius=6.0)
    p, R = random_poses(cfg, np.random.default_rng(cfg.n_agents + len(CASES)), 3.5)
    obs, V, _, hit = sense(cfg, p, R)
    layout = ObservationLayout(cfg.graph.max_degree, cfg.n_nearby, cfg.n_obstacle_slots)
    assert hit.any() and not hit.all()
    assert (V >= 0.5 * cfg.u_cap).any()  # a capped term
    for block in ("nearby", "obstacles"):
        mask = layout.get(obs, block, "mask")[..., 0]
        assert (mask == 1).any() and (mask == 0).any(), block


@pytest.mark.parametrize("n", [10, GRID_MIN_BODIES - 1])
def test_grid_and_all_pairs_give_the_same_outputs(n):
    """Below the threshold force_grid switches path: the same observations, clearance and hits
    bit for bit; V_i sums the same terms in another order (equal to rounding)."""
    cfg = make_config("crowd", n_agents=n)
    rng = np.random.default_rng(n)
    for box in (0.8, 2.0):
        p, R = random_poses(cfg, rng, box)
        a = sense(cfg, p, R, force_grid=False)
        b = assert_matches(cfg, p, R, force_grid=True)
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[2], b[2])
        assert np.array_equal(a[3], b[3])
        np.testing.assert_allclose(a[1], b[1], rtol=1e-13)


@pytest.mark.parametrize("c", [0, 1, 5, 8, 9, 16, 31, 45, 200])
def test_k_nearest_is_the_first_k_of_a_sort_by_distance_then_index(c):
    """``_k_nearest`` against numpy's lexsort of ``(d^2, j)``, on candidates with and without
    equal distances, for k below, at and above their count (both of its ranking paths)."""
    rng = np.random.default_rng(c)
    S2 = 4.0
    for trial in range(40):
        k = int(rng.integers(0, c + 3))
        if trial % 2:  # many equal distances: a few values, shuffled indices
            d2 = rng.choice(rng.uniform(0, S2, 3), c)
        else:
            d2 = rng.uniform(0, S2, c) ** 3 / S2 ** 2  # dense near 0, as a crowd's neighbours
        j = rng.permutation(10 * c)[:c].astype(np.int64)
        sel_j, sel_d2, rank = np.empty(c + 8, np.int64), np.empty(c + 8), np.empty(c + 8, np.int64)
        top_d, top_j = np.full(max(k, 1), np.nan), np.full(max(k, 1), -1, np.int64)
        got = _k_nearest(j.copy(), d2.copy(), c, k, S2, sel_j, sel_d2, rank, top_d, top_j)
        order = np.lexsort((j, d2))[:k]
        assert got == min(c, k)
        np.testing.assert_array_equal(top_j[:got], j[order])
        np.testing.assert_array_equal(top_d[:got], d2[order])


def test_the_hinted_sort_is_the_sort_by_distance_then_index_from_any_order():
    """``_sort_hinted`` (every candidate kept, the all-pairs search: body ``j``'s ``d^2`` at
    ``d2[j]``) against numpy's lexsort of ``(d^2, j)`` from every kind of kept order: the same
    bodies shuffled or sorted, other bodies, fewer, none; with and without equal distances. The
    kept order is the sorted one after, whatever it was before."""
    from envs.core.sensing import _sort_hinted

    rng = np.random.default_rng(11)
    for trial in range(400):
        n = int(rng.integers(1, 33))
        c = int(rng.integers(0, n))
        d2 = rng.choice(rng.uniform(0, 4.0, 3), n) if trial % 3 == 0 else rng.uniform(0, 4.0, n)
        cand = np.sort(rng.choice(n, c, replace=False)).astype(np.int64)  # index order
        want = cand[np.lexsort((cand, d2[cand]))]
        kind = trial % 4
        order = np.zeros(1 + n, np.int64)
        held = {0: rng.permutation(cand), 1: want,  # the same bodies
                2: rng.choice(n, min(c + 1, n), replace=False),  # others
                3: cand[:c // 2]}[kind]  # fewer
        order[0] = len(held)
        order[1:1 + len(held)] = held
        top_d, top_j = np.full(max(c, 1), np.nan), np.full(max(c, 1), -1, np.int64)
        assert _sort_hinted(cand, c, d2, order, top_d, top_j) == c
        np.testing.assert_array_equal(top_j[:c], want)
        np.testing.assert_array_equal(top_d[:c], d2[want])
        assert order[0] == c and np.array_equal(order[1:1 + c], want)


def test_a_float32_V_is_the_float64_V_rounded_once():
    """On the grid path the graph shares pass between sense_env's two passes: in float64, so a
    float32 ``V`` buffer gets the float64 result rounded once."""
    cfg = make_config("crowd", n_agents=GRID_MIN_BODIES + 12)
    p, R = random_poses(cfg, np.random.default_rng(3), 1.2)
    V64 = sense(cfg, p, R)[1]
    n = cfg.n_agents
    layout = ObservationLayout(cfg.graph.max_degree, cfg.n_nearby, cfg.n_obstacle_slots)
    indptr, nbr, wts = cfg.graph.csr()
    obs = np.zeros((n, layout.size), dtype=np.float32)
    V32, clear, hit = np.zeros(n, np.float32), np.zeros(n), np.zeros(n, dtype=np.bool_)
    sense_env(p, R, cfg.offsets, indptr, nbr, wts, np.ascontiguousarray(cfg.obstacle_centres),
              np.ascontiguousarray(cfg.obstacle_radii), cfg.v_c, cfg.w_c, cfg.collision_radius,
              cfg.avoidance_radius, cfg.sensing_radius, cfg.c_att, cfg.u_cap, cfg.collisions,
              cfg.n_nearby, cfg.n_obstacle_slots, cfg.graph.max_degree, obs, V32, clear, hit,
              False)
    np.testing.assert_array_equal(V32, V64.astype(np.float32))


def test_nearby_ties_go_to_the_smaller_index():
    """Six bodies at the same distance from body 0: with 3 slots, bodies 1, 2, 3 in that order."""
    cfg = make_config("crowd", n_agents=7, n_nearby=3, graph="complete")
    p = np.zeros((7, 3))
    p[1:] = 0.5 * np.array([[0, 0, 1], [1, 0, 0], [0, -1, 0], [-1, 0, 0], [0, 1, 0], [0, 0, -1]])
    R = np.tile(np.eye(3), (7, 1, 1))
    obs, *_ = assert_matches(cfg, p, R)
    layout = ObservationLayout(cfg.graph.max_degree, 3, cfg.n_obstacle_slots)
    np.testing.assert_array_equal(layout.get(obs, "nearby", "position")[0], p[1:4])


def test_V_matches_potential_shares_with_u_cap_at_collision():
    """Two bodies closer than r: U is infinite there, each share gets u_cap / 4 for the pair."""
    cfg = make_config("crowd", n_agents=20, u_cap=7.5)
    rng = np.random.default_rng(9)
    p, R = random_poses(cfg, rng, 4.0)
    p[1] = p[0] + [0.5 * cfg.collision_radius, 0.0, 0.0]
    _, V, clear, hit = assert_matches(cfg, p, R)
    assert hit[0] and hit[1]
    assert clear[0] == pytest.approx(-0.5 * cfg.collision_radius, abs=1e-12)
    ref = potential_shares(p, R, cfg.offsets, cfg.graph.weights, r=cfg.collision_radius,
                           R_avoid=cfg.avoidance_radius, c_att=cfg.c_att, u_cap=cfg.u_cap)
    np.testing.assert_allclose(V, ref, rtol=1e-12)
    assert np.all(np.isfinite(V))


def test_isolated_body_clearance_is_capped_at_the_sensing_range():
    cfg = make_config("crowd", n_agents=10)
    p = np.arange(10)[:, None] * np.array([[100.0, 0.0, 0.0]])
    R = np.tile(np.eye(3), (10, 1, 1))
    _, _, clear, hit = assert_matches(cfg, p, R)
    assert np.all(clear == cfg.sensing_radius - cfg.collision_radius) and not hit.any()


def test_the_attitude_term_of_V_i_is_scaled_by_c_att():
    """SPEC 6: ``V_i = 1/2 sum_j w_ij |z_i - z_j|^2 + c_att/2 sum_j w_ij phi(R_i^T R_j)`` (no
    avoidance terms in sync), written out here, at c_att = 2.5 and 0: the two differ by exactly
    2.5 times the attitude sum, which is far from zero on these poses."""
    from envs.core.so3 import phi

    rng = np.random.default_rng(25)
    base = make_config("sync", c_att=2.5)
    p, R = random_poses(base, rng, 1.0)
    W = base.graph.weights
    z = p + base.offsets
    pos = 0.5 * np.einsum("ij,ij->i", W, np.sum((z[:, None] - z[None]) ** 2, axis=-1))
    att = 0.5 * np.einsum("ij,ij->i", W, phi(np.einsum("ikl,jkm->ijlm", R, R)))
    assert att.min() > 0.05  # the attitude term matters in every share
    V = {}
    for c_att in (2.5, 0.0):
        cfg = make_config("sync", c_att=c_att)
        V[c_att] = assert_matches(cfg, p, R)[1]
        np.testing.assert_allclose(V[c_att], pos + c_att * att, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(V[2.5] - V[0.0], 2.5 * att, rtol=1e-9)


@pytest.mark.parametrize("force_grid", [False, True])
def test_bodies_exactly_r_apart_collide(force_grid):
    """SPEC 4: bodies collide at ``|p_i - p_j| <= r``. r = 0.25 and bodies 0.25 apart along x
    (an exact distance): both hit, with clearance 0; a pair 0.25 + 2^-20 apart does not."""
    cfg = make_config("crowd", n_agents=4, collision_radius=0.25, avoidance_radius=0.5,
                      init_spacing=0.6)
    R = np.tile(np.eye(3), (4, 1, 1))
    p = np.array([[0.0, 0.0, 0.0], [0.25, 0.0, 0.0],
                  [10.0, 0.0, 0.0], [10.0, 0.25 + 2.0 ** -20, 0.0]])
    _, _, clear, hit = assert_matches(cfg, p, R, force_grid)
    np.testing.assert_array_equal(hit, [True, True, False, False])
    np.testing.assert_array_equal(clear[:2], 0.0)
    assert np.all(clear[2:] > 0.0)


def test_a_body_exactly_r_from_an_obstacle_surface_collides():
    """SPEC 4: body ``i`` collides with obstacle ``k`` at ``|p_i - o_k| - rho_k <= r``. Obstacle
    of radius 0.5 at the origin, r = 0.25: bodies at distance 0.75 (exact, on two axes) hit, one
    at 0.75 + 2^-20 does not."""
    cfg = make_config("sync", obstacles=[(0.0, 0.0, 0.0, 0.5)], collision_radius=0.25,
                      avoidance_radius=0.5)
    R = np.tile(np.eye(3), (4, 1, 1))
    p = np.array([[0.75, 0.0, 0.0], [0.0, -0.75, 0.0], [0.0, 0.0, 0.75 + 2.0 ** -20],
                  [10.0, 0.0, 0.0]])
    _, _, clear, hit = assert_matches(cfg, p, R)
    np.testing.assert_array_equal(hit, [True, True, False, False])
    np.testing.assert_array_equal(clear[:2], 0.0)


def test_an_obstacle_surface_exactly_at_the_sensing_radius_gets_no_slot():
    """SPEC 4's obstacle slots hold surfaces closer than the sensing radius S (``ds < S``):
    obstacle of radius 0.5 at the origin, S = 1. A body whose surface distance is exactly 1 (at
    1.5 on an axis) has an empty slot; one at 1 - 2^-10 and one at 0.75 have it, pointing at
    the closest surface point."""
    cfg = make_config("sync", obstacles=[(0.0, 0.0, 0.0, 0.5)], collision_radius=0.25,
                      avoidance_radius=0.5, sensing_radius=1.0)
    assert cfg.n_obstacle_slots == 1
    R = np.tile(np.eye(3), (4, 1, 1))
    inside = 1.5 - 2.0 ** -10
    p = np.array([[1.5, 0.0, 0.0], [0.0, 0.0, -1.5], [0.0, inside, 0.0], [0.0, 0.0, 1.25]])
    obs, *_ = assert_matches(cfg, p, R)
    layout = ObservationLayout(cfg.graph.max_degree, cfg.n_nearby, cfg.n_obstacle_slots)
    np.testing.assert_array_equal(layout.get(obs, "obstacles", "mask")[:, 0, 0], [0, 0, 1, 1])
    point = layout.get(obs, "obstacles", "point")[:, 0]
    np.testing.assert_array_equal(point[:2], 0.0)
    np.testing.assert_allclose(point[2:], [[0.0, 0.5 - inside, 0.0], [0.0, 0.0, -0.75]],
                               rtol=0, atol=1e-7)
