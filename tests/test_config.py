"""``make_config`` / ``Config``: presets, every override field, replace, obstacles and offsets
(SPEC 3, 4)."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from envs import SCENARIOS, Config, make_config
from envs.config import FIELD_NAMES, MAX_AGENTS, MAX_OBSTACLE_SLOTS
from envs.core.graph import SEED_LAPLACIAN, Graph

BASE = "nonholonomic"  # 5 bodies, ring, m = 1, collisions off: every field can vary from here


# ---------------------------------------------------------------------------- presets
@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_make_config_builds_each_scenario(scenario):
    cfg = make_config(scenario)
    assert isinstance(cfg, Config)
    assert cfg.scenario == scenario
    n = cfg.n_agents
    for name, value in SCENARIOS[scenario].items():
        if name in ("graph", "constraints", "obstacles", "offsets"):
            continue  # normalised to arrays / Graph: checked below
        assert getattr(cfg, name) == value, name
    assert isinstance(cfg.graph, Graph) and cfg.graph.n == n
    assert cfg.graph.is_strongly_connected
    assert cfg.constraints.shape == (n,) and cfg.constraints.dtype == np.int64
    assert cfg.offsets.shape == (n, 3)
    assert cfg.obstacles.ndim == 2 and cfg.obstacles.shape[1] == 4
    assert cfg.avoidance_radius > cfg.collision_radius > 0
    assert cfg.sensing_radius >= cfg.avoidance_radius
    if cfg.collisions:
        # SPEC 4: the formation itself is collision-free
        d = np.linalg.norm(cfg.offsets[:, None] - cfg.offsets[None], axis=-1)
        assert d[~np.eye(n, dtype=bool)].min() >= cfg.avoidance_radius - 1e-12


def test_presets_match_the_issue():
    """The set-ups named by issue 2 (SPEC 5.1-5.4)."""
    sync = make_config("sync")
    assert sync.n_agents == 4 and np.array_equal(sync.graph.laplacian, SEED_LAPLACIAN)
    assert not sync.graph.is_symmetric and (sync.constraints == 0).all()
    assert sync.init_attitude <= math.pi / 2
    nh = make_config("nonholonomic")
    assert nh.graph.is_symmetric and (nh.constraints == 1).all()
    uni = make_config("unicycle")
    assert uni.planar and (uni.constraints == 2).all() and uni.graph.is_symmetric
    fo = make_config("formation_obstacles")
    assert fo.n_agents == 6 and fo.collisions and len(fo.obstacles) > 0
    assert np.abs(fo.offsets).max() > 0 and fo.graph.is_symmetric
    crowd = make_config("crowd")
    assert 10 <= crowd.n_agents <= 20 and crowd.collisions and crowd.graph.is_symmetric
    assert np.abs(crowd.offsets).max() > 0


def test_unknown_scenario_is_a_keyerror_listing_the_presets():
    with pytest.raises(KeyError, match="unknown scenario 'synk'.*'sync'"):
        make_config("synk")


@pytest.mark.parametrize("typo, suggestion", [
    ("max_step", "max_steps"), ("avoidance_radious", "avoidance_radius"),
    ("n_agent", "n_agents"), ("max_cycles", "max_steps"), ("rewardmode", "reward_mode"),
])
def test_misspelled_override_is_a_keyerror_with_a_suggestion(typo, suggestion):
    hint = f"unknown config field '{typo}'; did you mean '{suggestion}'"
    with pytest.raises(KeyError, match=hint):
        make_config("sync", **{typo: 1})


# ---------------------------------------------------------------------------- every field
DISCONNECTED = np.kron(np.eye(2), np.ones((2, 2))) - np.eye(4)  # two separate pairs
DISCONNECTED = np.pad(DISCONNECTED, ((0, 1), (0, 1)))  # and an isolated fifth body

# field -> (valid value, normalised value or None for "== valid", extra overrides,
#           [invalid values ...])  all relative to BASE
FIELDS = {
    "n_agents": (7, None, {}, [1, 0, 2.5, True, "5"]),
    "graph": ("complete", None, {}, [DISCONNECTED, np.ones((3, 3)) - np.eye(3), -np.ones((5, 5)),
                                     None]),
    "graph_weight": (2.5, None, {}, [0.0, -1.0, math.nan, "2"]),
    "constraints": ([0, 1, 2, 1, 0], [0, 1, 2, 1, 0], {}, [3, -1, [0, 1], 1.5, [0, 1, 2, 3, 0],
                                                          True]),
    "planar": (True, None, {"constraints": 2}, ["yes", 1, None]),
    "obstacles": ([(5.0, 5.0, 5.0, 0.5)], [[5.0, 5.0, 5.0, 0.5]], {},
                  [[(0, 0, 0, -1.0)], [(1, 2, 3)], [(math.nan, 0, 0, 1)], "abc",
                   {"centres": [[1, 2, 3, 4]], "radii": [1]}]),
    "offsets": ("circle", None, {}, ["hexagon", np.zeros((4, 3)), [["a"] * 3] * 5,
                                     np.full((5, 3), math.inf)]),
    "formation_spacing": (2.0, None, {}, [0.0, -1.0]),
    "collision_radius": (0.1, None, {}, [0.0, -0.1, 0.6, 0.7]),
    "avoidance_radius": (1.0, None, {}, [0.2, 0.1, math.inf]),
    "collisions": (True, None, {"offsets": "circle"}, [1, "on", None]),
    "sensing_radius": (3.0, None, {}, [0.5, 0.0, -1.0]),
    "n_nearby": (2, None, {}, [-1, 1.5, "2"]),
    "n_obstacle_slots": (0, None, {}, [-1, 0.5]),
    "dt": (0.01, None, {}, [0.0, -0.05, math.nan, math.inf, "0.05", True]),
    "max_steps": (10, None, {}, [0, -3, 10.5, "10"]),
    "v_max": (2.0, None, {}, [0.0, -1.0]),
    "w_max": (3.0, None, {}, [0.0, -1.0]),
    "v_c": ((0.1, 0.0, 0.2), [0.1, 0.0, 0.2], {}, [(1, 2), (math.nan, 0, 0), "abc", [1, [2], 3]]),
    "w_c": ((0.0, 0.0, 0.3), [0.0, 0.0, 0.3], {}, [(1, 2, 3, 4), (0, math.inf, 0)]),
    "c_att": (0.0, None, {}, [-1.0]),
    "reward_mode": ("progress", None, {}, ["reward", None, 0]),
    "log_progress_c": (1e-2, None, {}, [0.0, -1e-3, math.inf, "0.001"]),
    "reward_scale": (2.0, None, {}, [0.0, -1.0]),
    "effort_weight": (0.1, None, {}, [-0.1]),
    "collision_penalty": (0.0, None, {}, [-1.0]),
    "u_cap": (10.0, None, {}, [0.0, -1.0]),
    "eps_p": (0.5, None, {}, [0.0]),
    "eps_R": (0.5, None, {}, [0.0, -0.1]),
    "init": ("ring", None, {}, ["grid", None]),
    "init_center": ((1.0, 2.0, 3.0), [1.0, 2.0, 3.0], {}, [(1.0, 2.0), "origin"]),
    "init_spacing": (2.0, None, {}, [0.0, 0.2]),
    "init_fill": (0.5, None, {}, [0.0, 1.5]),
    "init_radius": (3.0, None, {}, [0.0]),
    "init_jitter": (0.0, None, {}, [0.5, -0.1]),
    "init_attitude": (0.0, None, {}, [4.0, -0.1]),
}


def test_the_field_table_covers_every_config_field():
    assert set(FIELDS) == set(FIELD_NAMES)


def _valued(x):
    return x.tolist() if isinstance(x, np.ndarray) else x


@pytest.mark.parametrize("name", list(FIELDS))
def test_every_field_accepts_a_valid_value(name):
    valid, normalised, extra, _ = FIELDS[name]
    cfg = make_config(BASE, **extra, **{name: valid})
    got = getattr(cfg, name)
    if name == "graph":
        assert got == Graph.named("complete", cfg.n_agents)
    elif name == "offsets":
        assert got.shape == (cfg.n_agents, 3) and np.abs(got).max() > 0
    else:
        assert _valued(got) == (valid if normalised is None else normalised)


@pytest.mark.parametrize("name, bad", [(n, b) for n, (_, _, _, bads) in FIELDS.items()
                                       for b in bads],
                         ids=lambda x: x if isinstance(x, str) else None)
def test_every_field_rejects_an_invalid_value_naming_the_field(name, bad):
    _, _, extra, _ = FIELDS[name]
    with pytest.raises(ValueError) as err:
        make_config(BASE, **extra, **{name: bad})
    msg = str(err.value)
    assert name in msg, msg  # for r >= R the message names both radii
    assert "expected" in msg or "must" in msg, msg


@pytest.mark.parametrize("overrides, field", [
    ({"planar": True, "constraints": 1}, "constraints"),           # unicycle needs m = 2
    ({"planar": True, "constraints": 2, "v_c": (0, 0, 1)}, "v_c"),  # reference off the plane
    ({"planar": True, "constraints": 2, "obstacles": [(1, 1, 1, 0.5)]}, "obstacles"),
    ({"planar": True, "constraints": 2, "init_center": (0, 0, 1)}, "init_center"),
    ({"collisions": True}, "offsets"),                              # rendezvous vs avoidance
    ({"graph": "seed_example"}, "seed_example"),                    # it has 4 bodies, not 5
    ({"graph": "hexagon"}, "hexagon"),
])
def test_inconsistent_combinations_are_rejected_naming_the_field(overrides, field):
    with pytest.raises((ValueError, KeyError), match=field):
        make_config(BASE, **overrides)


def test_r_not_below_R_is_rejected_citing_both_radii():
    for r, R in ((0.5, 0.5), (0.6, 0.4)):
        with pytest.raises(ValueError, match=r"avoidance_radius.*R > collision_radius"):
            make_config(BASE, collision_radius=r, avoidance_radius=R)


def test_graph_accepts_a_weight_matrix_and_a_graph():
    W = Graph.from_laplacian(SEED_LAPLACIAN).weights
    a = make_config("sync", graph=W.tolist())
    b = make_config("sync", graph=Graph(W))
    assert a.graph == b.graph == Graph(W)
    assert np.array_equal(a.graph.laplacian, SEED_LAPLACIAN)


@pytest.mark.parametrize("name", ["ring", "complete", "line", "star", "grid"])
def test_every_named_graph_is_connected_at_every_size(name):
    for n in (2, 3, 5, 9):
        cfg = make_config(BASE, n_agents=n, graph=name)
        assert cfg.graph.is_strongly_connected and cfg.graph.is_symmetric


def test_a_graph_whose_hub_would_make_huge_observations_is_refused():
    """Every body's observation has max-degree neighbour slots of 14 floats: a 20,000-body star
    asked BatchSim for 20.9 GiB and ended in numpy's MemoryError. Past complete's bound (999
    neighbours a body) a named or given graph is refused where the config is built."""
    import scipy.sparse as sp

    from envs.config import MAX_DEGREE

    assert make_config("crowd", n_agents=MAX_DEGREE + 1, graph="star").graph.max_degree == \
        MAX_DEGREE
    with pytest.raises(ValueError, match="config field 'graph'.*at most 999 neighbours.*got "
                                         "'a body with 19999 neighbours'"):
        make_config("crowd", n_agents=20000, graph="star")
    n = 3000  # a star given as a sparse matrix is held to the same bound
    hub = sp.coo_matrix((np.ones(2 * (n - 1)), (np.r_[np.zeros(n - 1), np.arange(1, n)],
                                                np.r_[np.arange(1, n), np.zeros(n - 1)])),
                        shape=(n, n))
    with pytest.raises(ValueError, match="at most 999 neighbours"):
        make_config("crowd", n_agents=n, graph=hub.tocsr())


def test_graph_weight_scales_the_named_graph():
    a = make_config(BASE, graph="ring")
    b = make_config(BASE, graph="ring", graph_weight=2.5)
    assert np.array_equal(b.graph.weights, 2.5 * a.graph.weights)


def test_graph_weight_scales_named_graphs_only_so_to_dict_round_trips():
    """A weight matrix or Graph carries its own weights, whatever graph_weight says: a
    scenario's own weight (gap_swap's 0.4) with a user's matrix, and to_dict's already-scaled
    matrix beside its graph_weight, rebuild the same graph."""
    W = 2.0 * (np.ones((2, 2)) - np.eye(2))
    assert make_config("gap_swap", graph=W).graph == Graph(W)
    for name, kw in (("gap_swap", {}), ("sync", {"graph_weight": 2.5})):
        cfg = make_config(name, **kw)
        d = cfg.to_dict()
        assert make_config(d.pop("scenario"), **d).graph == cfg.graph


def test_defaults_derived_from_other_fields():
    cfg = make_config(BASE, avoidance_radius=0.8, obstacles=[(9, 9, 9, 1.0)] * 6)
    assert cfg.sensing_radius == 1.6                     # 2 R
    assert cfg.n_nearby == 4                             # min(n - 1, 12)
    assert make_config("crowd", n_agents=30).n_nearby == 12
    assert cfg.n_obstacle_slots == 4                     # min(K, 4)
    assert (make_config(BASE, constraints=None).constraints == 0).all()
    assert (make_config("unicycle", constraints=None).constraints == 2).all()


def test_config_arrays_are_read_only():
    cfg = make_config("formation_obstacles")
    for arr in (cfg.offsets, cfg.obstacles, cfg.constraints, cfg.v_c, cfg.graph.weights):
        with pytest.raises(ValueError):
            arr.flat[0] = 1.0


def test_to_dict_is_json_and_round_trips():
    cfg = make_config("formation_obstacles", v_c=(0.1, 0, 0))
    d = cfg.to_dict()
    json.dumps(d)
    scenario = d.pop("scenario")
    again = make_config(scenario, **d)
    assert again.to_dict() == cfg.to_dict()


# ---------------------------------------------------------------------------- replace
def test_replace_applies_overrides_and_keeps_the_rest():
    cfg = make_config("crowd", n_agents=12)
    new = cfg.replace(dt=0.02, reward_mode="global")
    assert (new.dt, new.reward_mode, new.n_agents, new.scenario) == (0.02, "global", 12, "crowd")
    assert new.graph == cfg.graph and np.array_equal(new.offsets, cfg.offsets)
    assert (cfg.dt, cfg.reward_mode) == (0.05, "potential")  # the original is untouched
    # derived fields are recomputed from the raw ones
    assert cfg.replace(n_agents=9).graph == Graph.named("grid", 9)


def test_replace_validates():
    cfg = make_config("sync")
    with pytest.raises(ValueError, match="'dt'"):
        cfg.replace(dt=-1.0)
    with pytest.raises(KeyError, match="did you mean 'v_max'"):
        cfg.replace(vmax=2.0)
    assert cfg.dt == 0.05


def test_replace_on_a_directly_built_config_validates_it():
    cfg = Config(n_agents=3, graph="line", dt=0.02, collisions=False).replace(max_steps=9)
    assert isinstance(cfg.graph, Graph) and cfg.graph == Graph.named("line", 3)
    assert (cfg.dt, cfg.max_steps, cfg.constraints.tolist()) == (0.02, 9, [0, 0, 0])
    with pytest.raises(ValueError, match="'dt'"):
        Config(dt=-1.0, collisions=False).replace()
    with pytest.raises(ValueError, match="'offsets'.*or collisions=False"):
        Config(collisions=True).replace()  # avoidance on with rendezvous offsets (SPEC 4)
    assert Config().replace().collisions is False  # the defaults are a valid rendezvous set-up


def test_a_copied_config_stays_frozen_and_replace_ignores_later_changes_to_given_arrays():
    """A pickled or deep-copied config cannot be changed past its checks (its arrays came back
    writable, and BatchSim trusts a built config: NaN offsets gave NaN observations), and
    replace() starts from the values given, not from the caller's arrays as they are now."""
    import copy
    import pickle

    from envs.core.batch import BatchSim, seeded_rng

    cfg = make_config("formation_obstacles")
    for dup in (pickle.loads(pickle.dumps(cfg)), copy.deepcopy(cfg)):
        for name in ("obstacles", "offsets", "constraints", "init_center", "v_c", "w_c"):
            with pytest.raises(ValueError, match="read-only"):
                getattr(dup, name)[...] = np.nan
        assert np.array_equal(BatchSim(dup).reset(seeded_rng(0)),
                              BatchSim(cfg).reset(seeded_rng(0)))
    off = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.0]])
    rows = np.array([[5.0, 5.0, 0.0, 0.5]])
    given = make_config("sync", offsets=off, obstacles=rows)
    off[1] = 50.0
    rows[0, 3] = 1e3
    new = given.replace(dt=0.1)
    assert new.offsets[1].tolist() == [1.0, 0.0, 0.0]
    assert new.obstacles.tolist() == [[5.0, 5.0, 0.0, 0.5]]
    for n in (5, 120):  # a nested list, small (deep-copied) and large (kept as an array)
        W = (np.ones((n, n)) - np.eye(n)).tolist()
        ring = make_config("sync", n_agents=n, graph=W)
        W[0][1] = 9.0
        assert ring.replace(dt=0.1).graph == ring.graph


def test_replace_and_batchsim_keep_a_config_subclass_and_its_fields():
    """A subclass (a lab's own config with a field or property of its own) stays one through
    replace() and BatchSim's validation, with its own fields' values."""
    import dataclasses

    from envs.core.batch import BatchSim

    @dataclasses.dataclass(frozen=True, eq=False)
    class Tagged(Config):
        tag: str = "untagged"

        @property
        def label(self) -> str:
            return f"{self.tag}-{self.n_agents}"

    plain = make_config("sync")
    cfg = Tagged(**{name: getattr(plain, name) for name in FIELD_NAMES}, tag="lab")
    new = cfg.replace(dt=0.02)
    assert type(new) is Tagged and (new.label, new.dt) == ("lab-4", 0.02)
    again = new.replace(v_max=2.0)  # now from the validated raw fields
    assert type(again) is Tagged and (again.tag, again.dt, again.v_max) == ("lab", 0.02, 2.0)
    sim = BatchSim(cfg)
    assert type(sim.cfg) is Tagged and sim.cfg.label == "lab-4"
    assert type(plain.replace()) is Config
    with pytest.raises(ValueError, match="'dt'"):
        cfg.replace(dt=-1.0)


# ---------------------------------------------------------------------------- obstacles
def test_obstacles_in_both_forms_agree():
    rows = [(1.0, 2.0, 3.0, 0.5), (-1.0, 0.0, 4.0, 1.5)]
    a = make_config(BASE, obstacles=rows)
    b = make_config(BASE, obstacles={"centres": [r[:3] for r in rows],
                                     "radii": [r[3] for r in rows]})
    assert np.array_equal(a.obstacles, b.obstacles)
    assert np.array_equal(a.obstacle_centres, np.array(rows)[:, :3])
    assert np.array_equal(a.obstacle_radii, [0.5, 1.5])
    one = make_config(BASE, obstacles={"centres": [1.0, 2.0, 3.0], "radii": 0.5})
    assert np.array_equal(one.obstacles, [[1.0, 2.0, 3.0, 0.5]])
    assert make_config(BASE, obstacles=()).obstacles.shape == (0, 4)


@pytest.mark.parametrize("bad", [
    {"centres": [[0, 0, 0]]},                                  # no radii
    {"centres": [[0, 0, 0]], "radii": [1.0], "extra": 1},      # unknown key
    {"centres": [[0, 0, 0], [1, 1, 1]], "radii": [1.0]},       # count mismatch
    {"centres": [[0, 0]], "radii": [1.0]},                     # not 3D
    {"centres": [[0, 0, 0]], "radii": [0.0]},                  # radius must be > 0
    {"centres": [["a", 0, 0]], "radii": [1.0]},
])
def test_bad_obstacle_dicts_are_rejected(bad):
    with pytest.raises(ValueError, match="'obstacles': expected"):
        make_config(BASE, obstacles=bad)


# ---------------------------------------------------------------------------- offsets
@pytest.mark.parametrize("n", [2, 3, 6, 9, 16])
def test_named_offsets(n):
    spacing = 1.3
    none = make_config(BASE, n_agents=n, offsets="none").offsets
    assert np.array_equal(none, np.zeros((n, 3)))
    for name in ("circle", "lattice"):
        d = make_config(BASE, n_agents=n, offsets=name, formation_spacing=spacing).offsets
        assert np.all(d[:, 2] == 0)                                    # in the xy-plane
        np.testing.assert_allclose(d.mean(axis=0), 0.0, atol=1e-12)    # centred
        dist = np.linalg.norm(d[:, None] - d[None], axis=-1)[~np.eye(n, dtype=bool)]
        np.testing.assert_allclose(dist.min(), spacing, rtol=1e-12)    # nearest = spacing
    circle = make_config(BASE, n_agents=n, offsets="circle", formation_spacing=spacing).offsets
    radii = np.linalg.norm(circle, axis=1)
    np.testing.assert_allclose(radii, radii[0], rtol=1e-12)            # on one circle
    if n > 2:  # adjacent bodies exactly one spacing apart
        adj = np.linalg.norm(circle - np.roll(circle, -1, axis=0), axis=1)
        np.testing.assert_allclose(adj, spacing, rtol=1e-12)


def test_offsets_as_an_array():
    d = np.arange(15, dtype=float).reshape(5, 3)
    assert np.array_equal(make_config(BASE, offsets=d).offsets, d)
    with pytest.raises(ValueError, match="'offsets'.*z = 0"):
        make_config("unicycle", offsets=d)


def test_formation_offsets_closer_than_R_rejected_with_collisions_on():
    R = 0.6
    with pytest.raises(ValueError, match=r"'offsets'.*avoidance_radius = 0.6.*bodies \d and \d"):
        make_config("formation_obstacles", formation_spacing=0.9 * R)
    close = np.zeros((6, 3))
    close[:, 0] = np.arange(6) * 1.0
    close[5] = close[4] + (0.5 * R, 0, 0)
    with pytest.raises(ValueError, match="bodies 4 and 5"):
        make_config("formation_obstacles", offsets=close)
    # exactly R apart is allowed; collisions off allows anything
    assert make_config("formation_obstacles", formation_spacing=R).formation_spacing == R
    loose = make_config("formation_obstacles", formation_spacing=0.1, collisions=False)
    assert loose.formation_spacing == 0.1


# ---------------------------------------------------------------------------- finite world
@pytest.mark.parametrize("override,field", [
    (dict(v_max=1e8, dt=1.0, max_steps=100), "v_max"),       # reach 1e10 > 1e9
    (dict(w_max=1e5, dt=0.05), "w_max"),                      # 5000 rad in one step
    (dict(dt=1e200), "dt"),
    (dict(init_center=(1e160, 0.0, 0.0)), "init_center"),
    (dict(offsets=np.full((4, 3), 1e12)), "offsets"),
    (dict(obstacles=[(1e12, 0.0, 0.0, 1.0)]), "obstacles"),
    (dict(init_fill=1e-9), "init_fill"),                      # 4e9 lattice sites
])
def test_values_that_could_overflow_the_state_are_rejected(override, field):
    with pytest.raises(ValueError, match=f"'{field}'"):
        make_config("sync", **override)


def test_reach_at_the_limit_is_accepted():
    cfg = make_config("sync", v_max=1e3, dt=1.0, max_steps=10**6)  # reach exactly 1e9
    assert cfg.v_max * cfg.dt * cfg.max_steps == 1e9


# ---------------------------------------------------------------------------- hostile values
@pytest.mark.parametrize("field, bad", [
    ("max_steps", 2**63), ("max_steps", 2**64 - 1), ("max_steps", 10**30),  # int64 wraps
    ("n_agents", 10**30), ("n_agents", MAX_AGENTS + 1),      # before any graph is built
    ("n_obstacle_slots", 10**30), ("n_obstacle_slots", MAX_OBSTACLE_SLOTS + 1),
], ids=lambda x: x if isinstance(x, str) else f"{x:.3g}")
def test_integer_fields_are_bounded_naming_the_field(field, bad):
    # tiny reach per step, so that only the integer bound can refuse max_steps
    with pytest.raises(ValueError, match=f"config field '{field}': expected an integer >= \\d+ "
                                         "and <= \\d+"):
        make_config(BASE, v_max=1e-12, dt=1e-6, **{field: bad})


def test_n_nearby_is_capped_at_n_minus_one():
    for k in (4, 10**6, 10**30):
        assert make_config("sync", n_nearby=k).n_nearby == 3  # 4 bodies: 3 others to sense
    assert make_config("crowd", n_nearby=5).n_nearby == 5
    assert make_config("crowd", n_agents=1025, n_nearby=10**6).n_nearby == 1024  # the most slots


@pytest.mark.parametrize("field, bad", [
    ("graph", {"a": 1}),
    ("graph", np.array("ring")),
    ("graph", (np.ones((5, 5)) - np.eye(5)) * (1 + 1j)),  # imaginary parts must not be dropped
    ("reward_mode", np.array("potential")),
    ("reward_mode", np.array(["potential"])),
    ("init", np.array("lattice")),
    ("init", np.array(["lattice", "ring"])),
    ("dt", np.complex128(0.05)),
    ("dt", np.array([0.05])),
    ("dt", 10**400),
    ("obstacles", {"centres": [[5, 5, 5]], "radii": [1 + 1j]}),
], ids=lambda x: x if isinstance(x, str) else type(x).__name__)
def test_values_of_the_wrong_kind_are_a_valueerror_naming_the_field(field, bad):
    with pytest.raises(ValueError) as err:
        make_config(BASE, **{field: bad})
    msg = str(err.value)
    assert f"config field '{field}': expected" in msg and "\n" not in msg, msg
    assert len(msg) < 400, msg  # a matrix's repr is cut short


def test_a_boolean_adjacency_is_a_weight_matrix_of_ones():
    A = Graph.named("ring", 5).weights > 0
    assert make_config(BASE, graph=A).graph == Graph.named("ring", 5)


def test_an_error_prints_its_value_apart_from_the_bound_it_misses():
    """A value just past its bound is printed with the digits that tell them apart (was "0.6
    apart" against avoidance_radius = 0.6, "1e+09 from the origin, beyond 1e+09")."""
    from envs.core.initial import distinct

    assert distinct(0.5999999, 0.6) == "0.5999999" and distinct(0.25, 0.6) == "0.25"
    assert distinct(1e9 + 0.1, 1e9, 3) == "1000000000.1"
    with pytest.raises(ValueError, match="are 0.5999999 apart"):
        make_config("crowd", offsets="circle", formation_spacing=0.5999999)
    with pytest.raises(ValueError, match=r"puts bodies 1000000000\.\d+ from the origin"):
        make_config("crowd", init_center=(999999999.5, 0, 0))


def test_configs_are_equal_by_value_through_pickle_copy_and_replace_and_hash_alike():
    """A pickled, copied or rebuilt config equals its original (it compared by identity, so
    none did); a change of any field makes it another, the scenario label aside."""
    import copy
    import pickle

    cfg = make_config("formation_obstacles")
    same = [pickle.loads(pickle.dumps(cfg)), copy.deepcopy(cfg), cfg.replace(),
            make_config("formation_obstacles")]
    for other in same:
        assert other == cfg and hash(other) == hash(cfg)
    assert len({cfg, *same}) == 1
    for change in (dict(dt=0.04), dict(obstacles=[[5.0, 5.0, 0.0, 0.5]]), dict(graph="line"),
                   dict(v_c=(0.1, 0.0, 0.0)), dict(collisions=False)):
        assert cfg.replace(**change) != cfg, change
    from envs.config import build_config

    plain = {k: v for k, v in cfg.to_dict().items() if k != "scenario"}
    assert build_config(plain) == cfg  # from plain Python fields, labelled "custom"
    assert cfg != "formation_obstacles" and cfg.__eq__(None) is NotImplemented
    assert make_config("sync", v_c=(-0.0, 0.0, 0.0)) == make_config("sync")  # as -0.0 == 0.0
    import scipy.sparse as sp

    from envs.config import Config

    W = sp.csr_array(np.ones((3, 3)) - np.eye(3))
    raw = Config(n_agents=3, graph=W)  # unvalidated: its fields as given
    twin = Config(n_agents=3, graph=W.copy())
    assert raw == twin and hash(raw) == hash(twin)
    assert raw != Config(n_agents=3, graph=2 * W)


_UP, _DOWN = math.inf, -math.inf


@pytest.mark.parametrize("scenario,field,edge,direction,extra", [
    ("crowd", "sensing_radius", 0.6, _DOWN, {}),  # S >= R = 0.6
    ("crowd", "dt", 1e-9, _DOWN, {"max_steps": 10}),  # MIN_DT
    ("crowd", "w_max", 2000.0, _UP, {"dt": 0.5}),  # w_max * dt <= 1000
    ("crowd", "init_fill", 1.0, _UP, {}),  # a fraction <= 1
    ("crowd", "u_cap", 1e15, _UP, {}),  # the penalties' limit
    ("crowd", "collision_penalty", 1e15, _UP, {}),
    ("crowd", "init_attitude", math.pi, _UP, {}),
    ("crowd", "init_spacing", np.nextafter(0.2, 1.0), _DOWN, {"init_jitter": 0.0}),  # > r
], ids=lambda v: v if isinstance(v, str) else None)
def test_each_bound_admits_its_edge_and_refuses_the_next_float_beyond(scenario, field, edge,
                                                                      direction, extra):
    """The documented bounds, at the last float: `>=`/`<=` bounds take the edge itself, strict
    ones take the first float inside; the next float beyond is refused naming the field."""
    make_config(scenario, **{field: edge}, **extra)
    with pytest.raises(ValueError, match=repr(field)):
        make_config(scenario, **{field: float(np.nextafter(edge, direction))}, **extra)


def test_the_smallest_counts_and_the_conditions_of_the_bounds_hold():
    """n_nearby = 0 and max_steps = 1 are valid; the lattice's spacing bound does not apply to a
    ring start; a planar reference motion may turn about z only (w_c's y entry checked too);
    too many nearby slots are refused naming n_nearby."""
    assert make_config("crowd", n_nearby=0).n_nearby == 0
    assert make_config("crowd", max_steps=1).max_steps == 1
    make_config("crowd", init="ring", init_spacing=0.1)
    make_config("unicycle", w_c=(0.0, 0.0, 0.3))
    for w_c in ((0.0, 0.3, 0.0), (0.3, 0.0, 0.0)):
        with pytest.raises(ValueError, match="v_c/w_c"):
            make_config("unicycle", w_c=w_c)
    with pytest.raises(ValueError, match="'n_nearby'"):
        make_config("crowd", n_agents=1100, n_nearby=1025, graph="ring", collisions=False)
