"""envs.core.start_draws: one compiled call draws what numpy's own calls draw (SPEC 1)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from envs import make_config
from envs.core.batch import seeded_rng
from envs.core.start_draws import COMPILED_MIN_ENVS, _bounded, bitgen_addresses, draw_starts


def numpy_draws(cfg, rng, pop):
    """The reference: one env's numbers by numpy's Generator methods, in the documented order."""
    n = cfg.n_agents
    out = {}
    if cfg.init == "lattice":
        out["chosen"] = rng.choice(pop, size=n, replace=False)
        out["unit"] = rng.uniform(-1.0, 1.0, size=(n, 3))
    else:
        j = cfg.init_jitter
        out["phase"] = rng.uniform(0.0, 2.0 * math.pi)
        out["ring"] = np.stack([rng.uniform(-j, j, n) for _ in range(2 if cfg.planar else 3)])
    if cfg.planar:
        out["angle"] = rng.uniform(-cfg.init_attitude, cfg.init_attitude, n)
    else:
        out["axis"] = rng.normal(size=(n, 3))
        out["angle"] = rng.uniform(0.0, cfg.init_attitude, n)
    return out


CASES = [  # (scenario, overrides, lattice sites)
    ("crowd", {}, 16),  # every site taken
    ("crowd", {}, 400),  # Floyd's algorithm
    ("crowd", dict(n_agents=300), 12_000),  # numpy's tail shuffle (> 10,000 sites, > 1/50 taken)
    ("crowd", dict(n_agents=150), 12_000),  # Floyd again, just under that share
    ("crowd", dict(n_agents=2), 2),
    ("unicycle", {}, 9),  # planar lattice
    ("formation_obstacles", {}, None),  # 3D ring
    ("unicycle", dict(init="ring", init_radius=3.0), None),  # planar ring
]


@pytest.mark.parametrize("name, overrides, pop", CASES)
@pytest.mark.parametrize("shared", [False, True])
@pytest.mark.parametrize("m", [1, COMPILED_MIN_ENVS, 5])
def test_draws_are_numpys_own_and_leave_each_generator_where_numpy_would(name, overrides, pop,
                                                                         shared, m):
    """On both paths: numpy's calls below COMPILED_MIN_ENVS envs, the compiled kernel from it."""
    cfg = make_config(name, **overrides)
    sites = None if pop is None else np.zeros((pop, 3))
    for seed in range(5):
        ours = [seeded_rng(seed)] * m if shared else [seeded_rng(seed + 10 * k) for k in range(m)]
        theirs = [seeded_rng(seed)] * m if shared else [seeded_rng(seed + 10 * k)
                                                        for k in range(m)]
        chosen, unit, phase, ring, axis, angle = draw_starts(cfg, ours, sites)
        for e in range(m):
            ref = numpy_draws(cfg, theirs[e], pop)
            got = dict(chosen=chosen[e], unit=unit[e], phase=phase[e],
                       ring=ring[e, :2 if cfg.planar else 3], axis=axis[e], angle=angle[e])
            for key, want in ref.items():
                assert np.asarray(got[key]).tobytes() == np.asarray(want).tobytes(), (key, e)
        for g, h in zip(ours, theirs):
            assert g.bit_generator.state == h.bit_generator.state
            assert g.random() == h.random()


@pytest.mark.parametrize("bit_generator", [np.random.MT19937, np.random.Philox,
                                           np.random.SFC64])
def test_draws_work_on_any_of_numpys_bit_generators(bit_generator):
    cfg = make_config("crowd")
    ours = np.random.Generator(bit_generator(7))
    theirs = np.random.Generator(bit_generator(7))
    chosen, unit, _, _, axis, angle = draw_starts(cfg, [ours, ours], np.zeros((50, 3)))
    for e in range(2):
        ref = numpy_draws(cfg, theirs, 50)
        np.testing.assert_array_equal(chosen[e], ref["chosen"])
        np.testing.assert_array_equal(unit[e], ref["unit"])
        np.testing.assert_array_equal(axis[e], ref["axis"])
        np.testing.assert_array_equal(angle[e], ref["angle"])
    np.testing.assert_array_equal(ours.random(5), theirs.random(5))


@pytest.mark.parametrize("rng", [0, 1, 2, 6, 2**31 - 1, 2**31, 2**32 - 3, 2**32 - 2])
def test_bounded_draw_is_numpys_integers(rng):
    ours, theirs = seeded_rng(3), seeded_rng(3)
    address = bitgen_addresses([ours])[0]
    got = [_bounded(address, rng) for _ in range(200)]
    want = theirs.integers(0, rng + 1, size=200)
    np.testing.assert_array_equal(got, want)
    assert ours.bit_generator.state == theirs.bit_generator.state
    assert max(got) <= rng


def test_fewer_sites_than_bodies_is_refused_before_any_draw():
    cfg = make_config("crowd")
    rng = seeded_rng(0)
    before = rng.bit_generator.state
    for m in (1, COMPILED_MIN_ENVS):
        with pytest.raises(ValueError, match="lattice sites"):
            draw_starts(cfg, [rng] * m, np.zeros((cfg.n_agents - 1, 3)))
    assert rng.bit_generator.state == before
