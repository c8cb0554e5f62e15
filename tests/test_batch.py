"""BatchSim's reset: one generator per env, and the ParallelEnv's seeded start (envs/core/batch.py)."""
import numpy as np
import pytest

from envs import rigid_body_sync_v0
from envs.core.batch import BatchSim, seeded_rng
from envs.scenarios import make_config


@pytest.mark.parametrize("scenario", ["sync", "formation_obstacles", "crowd"])
def test_env_e_reset_with_seed_s_starts_as_parallel_env_reset_seed_s(scenario):
    cfg = make_config(scenario)
    seeds = [5, 0, 123456789, 5]
    sim = BatchSim(cfg, num_envs=len(seeds))
    sim.reset([seeded_rng(s) for s in seeds])
    env = rigid_body_sync_v0.parallel_env(scenario)
    for e, s in enumerate(seeds):
        obs, _ = env.reset(seed=s)
        p, R = env.poses()
        assert np.array_equal(sim.p[e], p) and np.array_equal(sim.R[e], R)
        assert np.array_equal(sim.obs[e], np.stack([obs[a] for a in env.possible_agents]))
    # the same seed twice gives the same start; different seeds differ
    assert np.array_equal(sim.p[0], sim.p[3]) and not np.array_equal(sim.p[0], sim.p[1])


def test_seeded_rng_is_gymnasium_np_random():
    from gymnasium.utils import seeding

    for s in (0, 1, 2**40 + 3):
        a = seeded_rng(s).random(8)
        b = seeding.np_random(s)[0].random(8)
        assert np.array_equal(a, b)


def test_per_env_streams_do_not_depend_on_the_other_envs():
    """Resetting env 1 from its own generator gives the same start whether env 0 resets too."""
    cfg = make_config("formation_obstacles")
    a = BatchSim(cfg, num_envs=2)
    b = BatchSim(cfg, num_envs=2)
    a.reset([seeded_rng(7), seeded_rng(8)])
    b.reset([seeded_rng(8)], env_ids=[1])
    assert np.array_equal(a.p[1], b.p[1]) and np.array_equal(a.R[1], b.R[1])
    assert np.array_equal(b.p[0], np.zeros_like(b.p[0]))  # never reset


@pytest.mark.parametrize("bad", [
    dict(rng=[seeded_rng(0)]),  # one generator for two envs
    dict(rng=[seeded_rng(0), 3]),
    dict(rng=None),  # nothing to sample from
    dict(rng=seeded_rng(0), env_ids=[2]),
    dict(rng=seeded_rng(0), env_ids=[0.5]),
])
def test_bad_reset_arguments_raise_and_change_nothing(bad):
    cfg = make_config("sync")
    sim = BatchSim(cfg, num_envs=2)
    sim.reset(seeded_rng(1))
    before = (sim.p.copy(), sim.R.copy(), sim.obs.copy())
    with pytest.raises(ValueError, match="reset"):
        sim.reset(**bad)
    assert np.array_equal(sim.p, before[0]) and np.array_equal(sim.R, before[1])
    assert np.array_equal(sim.obs, before[2])
