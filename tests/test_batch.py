"""BatchSim (envs/core/batch.py): reset with one generator per env and the ParallelEnv's seeded
start; parallel envs, metrics every k steps, caps and 100,000 bodies."""
import os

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
    dict(rng=seeded_rng(0), env_ids=[1, 1]),  # the same env twice
    dict(rng=np.random.RandomState(0)),  # not a Generator, nor a sequence of them
    dict(rng=seeded_rng(0), positions=np.zeros((4, 3)) + 1j),  # complex: not dropped to real
    dict(rng=seeded_rng(0), rotations=np.tile(np.eye(3), (4, 1, 1)).astype(complex)),
    dict(rng=seeded_rng(0), positions=[["a"] * 3] * 4),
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


def test_an_env_never_reset_is_not_stepped():
    """Stepping an env that was never reset (its bodies all at the origin) is refused, naming
    it, before anything changes; once every stepped env was reset, steps go on."""
    sim = BatchSim(make_config("sync"), num_envs=3)
    with pytest.raises(ValueError, match="env 0 was never reset"):
        sim.step(np.zeros((3, 4, 6)))
    sim.reset([seeded_rng(1), seeded_rng(2)], env_ids=[0, 2])
    before = [a.copy() for a in sim._state_arrays()]
    with pytest.raises(ValueError, match="env 1 was never reset"):
        sim.step(np.zeros((3, 4, 6)))
    assert all(np.array_equal(a, b) for a, b in zip(sim._state_arrays(), before))
    sim.step(np.zeros((3, 4, 6)), active=np.array([True, False, True]))
    assert list(sim.t) == [1, 0, 1]
    sim.reset(seeded_rng(3), env_ids=[1])
    sim.step(np.zeros((3, 4, 6)))
    assert list(sim.t) == [2, 1, 2]


def test_a_batch_pickled_before_the_kept_order_steps_after_unpickling():
    """A pickle from before the kept nearby order and the never-reset guard (neither in its
    state) loads as a batch that keeps no order and steps as a freshly stepped twin does."""
    import pickle

    sim = BatchSim(make_config("crowd", n_agents=10), num_envs=2)
    sim.reset([seeded_rng(1), seeded_rng(2)])
    twin = pickle.loads(pickle.dumps(sim))
    old = pickle.loads(pickle.dumps(sim))
    state = dict(old.__dict__)
    for key in ("_order", "_never_reset", "_all_reset"):
        state.pop(key)
    old = BatchSim.__new__(BatchSim)
    old.__setstate__(state)
    assert old._order.shape == (2, 0, 0) and old._all_reset
    a = np.random.default_rng(0).uniform(-1, 1, (2, 10, 6))
    for s in (twin, old):
        s.step(a)
    assert all(np.array_equal(x, y) for x, y in zip(twin._state_arrays()[:-1],
                                                    old._state_arrays()[:-1]))


def test_ragged_positions_are_refused_naming_the_field():
    sim = BatchSim(make_config("sync"), num_envs=1)
    with pytest.raises(ValueError, match="reset: positions must be an array of real numbers"):
        sim.reset(seeded_rng(0), positions=[[0, 0, 0], [1, 0], [0, 1, 0], [1, 1, 0]])


def _nan_at(e, i):
    a = np.zeros((2, 4, 6))
    a[e, i, 3] = np.nan
    return a


@pytest.mark.parametrize("actions, active, message", [
    (np.zeros((1, 4, 6)), None, r"shape \(2, 4, 6\).*got \(1, 4, 6\)"),  # one env short
    (np.zeros((2, 4, 3)), None, r"shape \(2, 4, 6\).*got \(2, 4, 3\)"),  # unpadded
    (np.zeros((2, 4, 6), dtype=complex), None, "real numbers"),
    (_nan_at(1, 2), None, r"env 1, body 2 must be finite"),
    (np.full((2, 4, 6), np.inf), np.array([True, False]), r"env 0, body 0 must be finite"),
    (np.zeros((2, 4, 6)), np.ones(3, bool), r"active must be a bool array of shape \(2,\)"),
    (np.zeros((2, 4, 6)), np.full(2, 0.5), "active must be a bool array"),
    (np.zeros((2, 4, 6)), np.array([7, 0]), "active must be a bool array"),  # no flags
])
def test_bad_step_arguments_raise_and_change_nothing(actions, active, message):
    """The kernel reads the shape it was built for, and a NaN passes its clip: both refused
    before any state changes, naming the env and body."""
    sim = BatchSim(make_config("sync"), num_envs=2)
    twin = BatchSim(make_config("sync"), num_envs=2)
    for s in (sim, twin):
        s.reset([seeded_rng(1), seeded_rng(2)])
        s.step(np.full((2, 4, 6), 0.3))
    with pytest.raises(ValueError, match="^BatchSim.step: .*" + message):
        sim.step(actions, active=active)
    good = np.random.default_rng(0).uniform(-1, 1, (2, 4, 6))
    for s in (sim, twin):
        s.step(good)
    for x, y in zip(sim._state_arrays(), twin._state_arrays()):
        assert np.array_equal(x, y)


def _read_only(a):
    a = a.copy()
    a.setflags(write=False)
    return a


def test_step_takes_any_real_actions_as_float64():
    """float32, integer, non-contiguous and read-only actions step as their float64 copy does;
    read-only ones (another numba type) compile no kernel anew."""
    a = np.random.default_rng(3).uniform(-1, 1, (2, 4, 6)).astype(np.float32)
    forms = [a, np.asfortranarray(a), a.astype(np.float64), np.round(a).astype(np.int64),
             _read_only(a.astype(np.float64))]
    warm = BatchSim(make_config("sync"), num_envs=2)
    warm.reset([seeded_rng(1), seeded_rng(2)])
    warm.step(a.astype(np.float64))  # this kernel's signature, compiled or loaded
    compiled = [len(k.signatures) for k in warm._kernels]
    runs = []
    for form in forms:
        sim = BatchSim(make_config("sync"), num_envs=2)
        sim.reset([seeded_rng(1), seeded_rng(2)])
        sim.step(form)
        runs.append(sim.p.copy())
    assert np.array_equal(runs[0], runs[1]) and np.array_equal(runs[0], runs[2])
    assert np.array_equal(runs[0], runs[4])
    assert not np.array_equal(runs[0], runs[3])  # the rounded actions are other actions
    assert [len(k.signatures) for k in warm._kernels] == compiled


# ---------------------------------------------------------------- parallel and scale (issue 8)


def _run(sim, seeds, steps, actions_seed=0):
    sim.reset([seeded_rng(s) for s in seeds])
    g = np.random.default_rng(actions_seed)
    out = []
    for k in range(steps):
        a = g.uniform(-1.5, 1.5, (sim.num_envs, sim.n, 6))
        active = None if k % 3 else g.random(sim.num_envs) < 0.8
        sim.step(a, active=active)
        out.append([x.copy() for x in (sim.p, sim.R, sim.obs, sim.V, sim.rewards, sim.e_p,
                                       sim.e_R, sim.t, sim.collisions, sim.terminated,
                                       sim.truncated, sim.clearance)])
        done = np.flatnonzero(sim.terminated | sim.truncated)
        if done.size:  # auto-reset, as a vector env does
            sim.reset([seeded_rng(1000 + k + int(e)) for e in done], env_ids=done)
            out.append([sim.p.copy(), sim.obs.copy()])
    return out


@pytest.mark.parametrize("scenario, overrides", [
    ("crowd", dict(n_agents=10, max_steps=25)),
    ("formation_obstacles", dict(reward_mode="log_progress")),
    ("crowd", dict(n_agents=60, reward_mode="global")),  # cell grid
])
def test_parallel_envs_are_bit_identical_to_serial(scenario, overrides):
    """Envs stepped (and auto-reset) by numba's threads give the serial results bit for bit."""
    cfg = make_config(scenario, **overrides)
    seeds = list(range(7))
    serial = _run(BatchSim(cfg, len(seeds), threads=1), seeds, 30)
    parallel = _run(BatchSim(cfg, len(seeds), threads=2), seeds, 30)
    assert len(serial) == len(parallel)
    for a, b in zip(serial, parallel):
        for x, y in zip(a, b):
            assert np.array_equal(x, y)


@pytest.mark.parametrize("scenario, overrides", [
    ("crowd", dict(n_agents=10)), ("crowd", dict(n_agents=32, max_steps=25)),
    ("formation_obstacles", {}), ("unicycle", dict(n_agents=7)), ("sync", dict(n_agents=2, graph="line"))])
def test_the_kept_nearby_order_changes_no_bit(scenario, overrides):
    """The few-bodies kernels keep each body's nearby order between steps and sort from it
    (sensing._sort_hinted): stepping with it kept, with none kept (an empty order: every sort
    a rank count, sensing._k_nearest) or with it scrambled among the same bodies gives the same
    state bit for bit, over 40 steps with auto-resets."""
    cfg = make_config(scenario, **overrides)
    sims = [BatchSim(cfg, 6, threads=1) for _ in range(3)]
    assert sims[0]._order.shape == (6, cfg.n_agents, 1 + min(cfg.n_nearby, cfg.n_agents - 1))
    sims[1]._order = np.zeros((6, 0, 0), np.int64)  # the kernels' type: none kept
    for s in sims:
        s.reset([seeded_rng(100 + e) for e in range(6)])
    rng = np.random.default_rng(5)
    kept_any = False
    for step in range(40):
        a = rng.uniform(-1, 1, (6, cfg.n_agents, 6))
        kept_any |= bool((sims[0]._order[..., 0] > 1).any())
        o = sims[2]._order
        for e, i in np.ndindex(o.shape[:2]):
            o[e, i, 1:1 + o[e, i, 0]] = rng.permutation(o[e, i, 1:1 + o[e, i, 0]])
        for s in sims:
            s.step(a)
            done = s.terminated | s.truncated
            if done.any():
                ids = np.flatnonzero(done)
                s.reset([seeded_rng(1000 * step + e) for e in ids], env_ids=ids)
        for x, y, z in zip(*(s._state_arrays()[:-1] for s in sims)):
            assert np.array_equal(x, y) and np.array_equal(x, z)
    assert kept_any or scenario != "crowd"  # (a crowd's bodies have several nearby)


@pytest.mark.parametrize("scenario, overrides", [
    ("crowd", dict(n_agents=32, max_steps=25)),
    ("formation_obstacles", dict(reward_mode="log_progress")),
    ("nonholonomic", dict(constraints=2, reward_mode="progress")),
    ("gap_swap", {}),
    ("sync", dict(reward_mode="global", n_agents=2, graph="line")),
])
@pytest.mark.parametrize("threads", [1, 2])
def test_few_bodies_kernels_are_bit_identical_to_the_full_ones(scenario, overrides, threads):
    """Up to SMALL_BODIES bodies the kernels without the grid and the pruned diameters (faster
    to compile) step, sense, score and auto-reset exactly as the full kernels do."""
    from envs.core.step_kernel import _FULL, _SMALL, SMALL_BODIES

    cfg = make_config(scenario, **overrides)
    assert cfg.n_agents <= SMALL_BODIES
    seeds = list(range(5))
    small = BatchSim(cfg, len(seeds), threads=threads)
    full = BatchSim(cfg, len(seeds), threads=threads)
    assert small._kernels is _SMALL
    full._small = False
    assert full._kernels is _FULL
    a = _run(small, seeds, 30)
    b = _run(full, seeds, 30)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        for u, v in zip(x, y):
            assert np.array_equal(u, v)


@pytest.mark.parametrize("scenario, overrides", [
    ("crowd", dict(n_agents=300, reward_mode="progress")),
    ("crowd", dict(n_agents=64, max_steps=5)),  # the smallest split, with truncations
    ("formation_obstacles", dict(n_agents=260, graph="ring", reward_mode="global",
                                 init_radius=25.0)),
])
def test_a_lone_large_env_split_between_threads_is_bit_identical(scenario, overrides):
    """One env of at least SPLIT_MIN_BODIES bodies on two threads (its bodies split between
    them, _kernel_bodies) steps, senses, scores and resets exactly as on one thread."""
    from envs.core.step_kernel import SPLIT_MIN_BODIES, _kernel_bodies

    cfg = make_config(scenario, **overrides)
    assert cfg.n_agents >= SPLIT_MIN_BODIES
    a = _run(BatchSim(cfg, 1, threads=1), [3], 12)
    b = _run(BatchSim(cfg, 1, threads=2), [3], 12)
    assert _kernel_bodies.signatures  # the split kernel ran
    assert len(a) == len(b)
    for x, y in zip(a, b):
        for u, v in zip(x, y):
            assert np.array_equal(u, v)


def test_a_split_env_measuring_every_third_step_is_bit_identical_to_one_thread():
    """A split env whose errors are due every third step only (its threads then sense even
    runs; the first and the last shorter ones when the errors are due) steps as on one thread."""
    cfg = make_config("crowd", n_agents=120)
    a = _run(BatchSim(cfg, 1, threads=1, metrics_every=3), [5], 9)
    b = _run(BatchSim(cfg, 1, threads=2, metrics_every=3), [5], 9)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        for u, v in zip(x, y):
            assert np.array_equal(u, v)


def test_a_split_env_in_three_runs_steps_as_on_one_thread():
    """The split kernel with 3 runs (more than this machine's threads: numba deals them out)
    steps an env as the serial kernel does, bit for bit, on its own copy of the state."""
    from envs.core.step_kernel import _kernel, _kernel_bodies

    cfg = make_config("crowd", n_agents=150)
    sim = BatchSim(cfg, 1, threads=1)
    sim.reset(seeded_rng(4))
    g = np.random.default_rng(1)
    one = [x.copy() for x in sim._state_arrays()]
    three = [x.copy() for x in sim._state_arrays()]
    on = np.ones(1, np.bool_)
    for _ in range(30):  # the attitudes leave the compact cloud at step 24 (spread search)
        a = g.uniform(-1, 1, (1, cfg.n_agents, 6))
        _kernel(False, on, False, one[0], one[1], a, sim._fc, sim._ic, *one[2:])
        _kernel_bodies(3, False, on, False, three[0], three[1], a, sim._fc, sim._ic, *three[2:])
        for u, v in zip(one, three):
            assert np.array_equal(u, v)


def test_a_split_env_without_a_grid_steps_as_on_one_thread():
    """A split env whose cells cannot be keyed in 63 bits (bodies 1e-6 apart at x = 1e9 with a
    sensing radius of 1e-10: cell indices near 1e19) checks all pairs, its threads' runs are
    runs of indices, and it steps as on one thread, bit for bit. (Bodies merely spread wide get
    wider cells, test_neighbours.py.)"""
    from envs.core.neighbours import build_grid
    from envs.core.so3 import random_rotations

    n = 80
    cfg = make_config("crowd", n_agents=n, collision_radius=2e-11, avoidance_radius=5e-11,
                      sensing_radius=1e-10)
    P = np.stack([1e9 - np.arange(n) * 1e-6, np.zeros(n), np.zeros(n)], axis=1)
    R = random_rotations(np.random.default_rng(3), n)
    assert build_grid(P, cfg.sensing_radius)[0].shape == (0,)
    out = []
    for threads in (1, 2):
        sim = BatchSim(cfg, 1, threads=threads)
        assert sim._split == (threads == 2)
        sim.reset(positions=P, rotations=R)
        g = np.random.default_rng(0)
        states = []
        for _ in range(5):
            # small moves: the bodies stay within ~1e-4, so the cells stay unkeyable
            sim.step(1e-9 * g.uniform(-1, 1, (1, n, 6)), active=np.ones(1, np.bool_))
            assert build_grid(sim.p[0], cfg.sensing_radius)[0].shape == (0,)
            states.append([x.copy() for x in sim._state_arrays()])
        out.append(states)
    for x, y in zip(*out):
        for u, v in zip(x, y):
            assert np.array_equal(u, v)


@pytest.mark.parametrize("n, chunks, w_first, w_last", [
    (1000, 2, 0.025, 0.055), (64, 2, 0.0, 0.0), (7, 3, 0.0, 0.0), (5, 4, 0.5, 0.5),
    (100_000, 3, 0.025, 0.055), (3, 1, 0.025, 0.055)])
def test_split_runs_cover_the_bodies_in_order_and_balance_the_threads(n, chunks, w_first, w_last):
    """_runs: runs from 0 to n, in order, none negative; run sizes plus each thread's extra
    work (n w_first on the first, n w_last on the last) within one body of an even share."""
    from envs.core.step_kernel import _runs

    b = _runs(n, chunks, w_first, w_last)
    assert b[0] == 0 and b[-1] == n and len(b) == chunks + 1
    sizes = np.diff(b)
    assert (sizes >= 0).all()
    if chunks == 1:
        return
    work = sizes + np.r_[n * w_first, np.zeros(chunks - 2), n * w_last]
    share = n * (1 + w_first + w_last) / chunks
    if share > n * max(w_first, w_last):  # no run had to be empty
        assert np.abs(work - share).max() <= 1.0


def test_a_batch_on_threads_uses_one_kernel_for_steps_and_single_env_resets(monkeypatch):
    """Auto-resetting one env of a threaded batch goes through the threaded kernel (one chunk),
    so a vector env compiles one kernel, not two."""
    import envs.core.batch as batch

    def serial(*args):
        raise AssertionError("the serial kernel was called")

    sim = BatchSim(make_config("crowd", n_agents=10, max_steps=4), 3, threads=2)
    monkeypatch.setattr(batch, "_SMALL", (serial, batch._SMALL[1]))
    out = _run(sim, [0, 1, 2], 10)
    assert any(len(x) == 2 for x in out)  # single-env resets happened


def test_the_kernel_follows_the_body_count_and_force_grid():
    from envs.core.step_kernel import _FULL, _SMALL, SMALL_BODIES

    assert BatchSim(make_config("crowd", n_agents=SMALL_BODIES))._kernels is _SMALL
    assert BatchSim(make_config("crowd", n_agents=SMALL_BODIES + 1))._kernels is _FULL
    assert BatchSim(make_config("crowd", n_agents=10), force_grid=True)._kernels is _FULL
    big = make_config("crowd", n_agents=100)
    if BatchSim(big).threads > 1:  # a lone env's bodies are split; never in a larger batch
        assert BatchSim(big, 1, threads=2)._split
        assert not BatchSim(big, 4, threads=2)._split
    assert not BatchSim(big, 1, threads=1)._split
    assert not BatchSim(make_config("crowd", n_agents=63), 1)._split


def test_thread_count_is_per_batch_and_checked():
    import numba

    cfg = make_config("sync")
    assert BatchSim(cfg, 4).threads == numba.config.NUMBA_NUM_THREADS
    assert BatchSim(cfg, 4, threads=1).threads == 1
    for bad in (0, numba.config.NUMBA_NUM_THREADS + 1, 1.5, True):
        with pytest.raises(ValueError, match="threads must be an integer in"):
            BatchSim(cfg, 4, threads=bad)
    with pytest.raises(ValueError, match="num_envs must be an integer >= 1"):
        BatchSim(cfg, 0)
    with pytest.raises(ValueError, match="metrics_every must be an integer >= 1"):
        BatchSim(cfg, 1, metrics_every=0)


def test_metrics_every_k_steps_keeps_the_last_value_between():
    cfg = make_config("crowd", n_agents=10)
    every = BatchSim(cfg, 2, metrics_every=1)
    sparse = BatchSim(cfg, 2, metrics_every=3)
    for sim in (every, sparse):
        sim.reset([seeded_rng(1), seeded_rng(2)])
    assert np.array_equal(every.e_p, sparse.e_p)  # a reset always measures
    g = np.random.default_rng(0)
    last = sparse.e_R.copy()
    for k in range(1, 10):
        a = g.uniform(-1, 1, (2, 10, 6))
        every.step(a)
        sparse.step(a)
        assert np.array_equal(every.p, sparse.p) and np.array_equal(every.rewards, sparse.rewards)
        if k % 3 == 0:
            assert np.array_equal(every.e_R, sparse.e_R) and np.array_equal(every.e_p, sparse.e_p)
            last = sparse.e_R.copy()
        else:
            assert np.array_equal(sparse.e_R, last)


def test_n_nearby_is_capped_at_n_minus_1():
    """issue 7 item 16: a 4-body env with n_nearby = 10**6 has 3 nearby slots, not 10**6."""
    cfg = make_config("sync", n_nearby=10**6)
    sim = BatchSim(cfg, 1)
    assert sim.layout.block("nearby").slots == 3
    sim.reset(seeded_rng(0))
    assert sim.obs.shape == (1, 4, sim.layout.size) and np.isfinite(sim.obs).all()


def test_a_100000_body_env_resets_and_steps():
    """issue 8: 100,000 bodies (cell grid, sparse graph) reset and take one step; the state
    stays finite and every body senses its neighbours."""
    n = 100_000
    cfg = make_config("crowd", n_agents=n)  # validated in ~0.3 s: no n x n matrix on the way
    sim = BatchSim(cfg, 1, metrics_every=10)
    sim.reset(seeded_rng(0))
    assert not sim.hit.any() and np.isfinite(sim.V).all()
    mask = sim.layout.get(sim.obs[0], "nearby", "mask")
    assert mask.sum(axis=1).min() >= 1
    sim.step(np.random.default_rng(0).uniform(-1, 1, (1, n, 6)))
    assert sim.t[0] == 1 and np.isfinite(sim.p).all() and np.isfinite(sim.obs).all()


@pytest.mark.parametrize("change, field", [
    (dict(dt=-1.0), "dt"),
    (dict(collision_radius=5.0), "avoidance_radius"),  # R <= r
    (dict(n_agents=3), "graph"),  # a 16-body graph for 3 bodies
    (dict(u_cap=float("nan")), "u_cap"),
])
def test_a_config_that_skipped_validation_is_validated_by_batchsim(change, field):
    """``dataclasses.replace`` builds a Config without ``build_config``'s checks; BatchSim
    validates it before any kernel sees it, naming the field, and keeps validated ones as given."""
    import dataclasses

    good = make_config("crowd")
    assert BatchSim(good, 1).cfg is good
    with pytest.raises(ValueError, match=f"config field '{field}'"):
        BatchSim(dataclasses.replace(good, **change), 1)
    same = BatchSim(dataclasses.replace(good), 1).cfg  # unchanged fields: validated, equal
    assert same is not good and same.to_dict() == good.to_dict()
    with pytest.raises(TypeError, match="must be an envs.config.Config"):
        BatchSim(good.to_dict(), 1)


def test_every_core_kernel_releases_the_gil():
    """issue 8: a caller's threads can overlap kernel calls (nogil on every compiled function)."""
    import importlib
    import pkgutil

    import envs.core
    from numba.core.registry import CPUDispatcher

    kernels = []
    for info in pkgutil.iter_modules(envs.core.__path__):
        mod = importlib.import_module(f"envs.core.{info.name}")
        kernels += [(f"{info.name}.{k}", v) for k, v in vars(mod).items()
                    if isinstance(v, CPUDispatcher)]
    assert len(kernels) > 30
    assert [k for k, v in kernels if not v.targetoptions.get("nogil")] == []


def _holds_array(ty):
    """Whether a value of numba type ``ty`` holds a reference-counted object (an array...)."""
    from numba.core.registry import cpu_target

    return cpu_target.target_context.data_model_manager[ty].has_nrt_meminfo()


def _callees(fn):
    """The numba dispatchers of envs.core that ``fn``'s code names (nested code included)."""
    from numba.core.registry import CPUDispatcher

    names, stack = set(), [fn.__code__]
    while stack:
        code = stack.pop()
        names.update(code.co_names)
        stack.extend(c for c in code.co_consts if hasattr(c, "co_names"))
    g = fn.__globals__
    return {nm: g[nm] for nm in names if isinstance(g.get(nm), CPUDispatcher)
            and g[nm].py_func.__module__.startswith("envs.core")}


def test_helpers_compiled_without_reference_counts_return_no_array():
    """envs.core.LEAF compiles the per-env, per-body and per-pair helpers without numba's
    reference counting. Such a function must never hand an array back (its caller would release
    a reference it never took), and the hot ones must keep the option (without it a 10-body step
    spends ~60 % of its time counting references)."""
    import importlib

    from envs.core import LEAF

    if LEAF.get("_nrt", True):
        pytest.skip("this numba has no _nrt option: every helper counts references")
    for scenario, n, threads in (("crowd", 10, 1), ("crowd", 80, 2), ("formation_obstacles", 6, 2)):
        sim = BatchSim(make_config(scenario, n_agents=n), 2 if n < 64 else 1, threads=threads)
        sim.reset(seeded_rng(0))
        sim.step(np.zeros((sim.num_envs, n, 6)))
    leaves = {}
    for name in ("step_kernel", "sensing", "neighbours", "metrics", "spread_search",
                 "pair_distance", "so3", "potentials"):
        mod = importlib.import_module(f"envs.core.{name}")
        for attr, obj in vars(mod).items():
            if getattr(obj, "targetoptions", {}).get("_nrt") is False:
                leaves[f"{name}.{attr}"] = obj
    for must in ("step_kernel._move", "step_kernel._graph_part", "step_kernel._sense_grid",
                 "step_kernel._sense_grid_env", "step_kernel._sense_all_pairs",
                 "step_kernel._score", "step_kernel._run_envs_small",
                 "sensing._k_nearest", "neighbours.scan", "neighbours.visit",
                 "so3.se3_step_scalars", "metrics.errors_env_small_ws"):
        assert must in leaves, f"{must} counts references again"
    # the per-pair helpers are inlined by numba into their callers: LLVM (numba 0.68) inlined
    # none of these calls between compiled functions, so each cost a call per pair, candidate
    # or body (the scan, the all-pairs visit and the SE(3) step)
    from envs.core import metrics, neighbours, pair_distance, potentials, so3, spread_search
    for fn in (pair_distance._fold, metrics._key, spread_search._absdot, potentials.avoidance_1,
               neighbours.scan, neighbours.visit_all_pairs, so3.se3_step_scalars,
               so3.exp_coefficients):
        assert fn.targetoptions.get("inline") == "always", f"{fn.__name__} is a call again"
    for name, disp in leaves.items():
        for sig, cres in disp.overloads.items():
            assert not _holds_array(cres.signature.return_type), \
                f"{name}{sig} returns an array without counting its reference"
        # what it calls must be LEAF too, or inlined (checked through): a plain njit callee
        # would inherit the option and its copy could serve callers that count references
        seen, todo = set(), [disp]
        while todo:
            for nm, callee in _callees(todo.pop().py_func).items():
                opts = callee.targetoptions
                if opts.get("inline") == "always":
                    if nm not in seen:
                        seen.add(nm)
                        todo.append(callee)
                else:
                    assert opts.get("_nrt") is False, f"{name} calls {nm}, which is not LEAF"


@pytest.mark.parametrize("scenario,n", [("sync", None), ("formation_obstacles", None),
                                        ("gap_swap", None), ("crowd", 20), ("crowd", 120)])
def test_every_observation_entry_is_written_each_step(scenario, n):
    """Sensing writes every entry of a body's row each step, empty slots as zeros: a buffer full
    of NaN before a step gives the same observations as a zeroed one."""
    cfg = make_config(scenario) if n is None else make_config(scenario, n_agents=n)
    a, b = BatchSim(cfg, 2), BatchSim(cfg, 2)
    for sim in (a, b):
        sim.reset([seeded_rng(3), seeded_rng(4)])
    g = np.random.default_rng(0)
    for _ in range(5):
        act = g.uniform(-1, 1, (2, a.n, 6))
        a.obs[:] = np.nan
        b.obs[:] = 0.0
        a.step(act, active=np.ones(2, bool))
        b.step(act, active=np.ones(2, bool))
        assert np.isfinite(a.obs).all() and np.array_equal(a.obs, b.obs)
    assert (a.obs == 0).any()  # some slots were empty, so the zeroing was exercised


_PLAIN_PYTHON_RUN = """
import sys
import numpy as np
import baselines
from envs import make_config, rigid_body_sync_v0
from envs.core.batch import BatchSim, seeded_rng
out = []
for scenario, name in (("sync", "passivity"), ("crowd", "avoidance"),
                       ("formation_obstacles", "nonholonomic_avoidance"), ("unicycle", "unicycle")):
    env = rigid_body_sync_v0.parallel_env(scenario, max_steps=4)
    obs, infos = env.reset(seed=1)
    policy = baselines.make(name, env)
    while env.agents:
        obs, rew, term, trunc, infos = env.step(policy.act(obs, infos))
        out += [np.ravel(list(obs.values())), list(rew.values())]
sim = BatchSim(make_config("crowd"), 3, threads=2)
sim.reset([seeded_rng(s) for s in range(3)])  # the compiled draws' path (2 envs or more)
sim.step(np.random.default_rng(1).uniform(-1, 1, (3, 16, 6)))
out += [sim.obs, sim.p, sim.R, sim.rewards, sim.e_p, sim.e_R]
np.save(sys.argv[1], np.concatenate([np.ravel(o).astype(np.float64) for o in out]))
"""


def test_numba_disable_jit_runs_the_env_as_plain_python_with_the_same_bits(tmp_path):
    """README: ``NUMBA_DISABLE_JIT=1`` runs every kernel as plain Python (to debug or trace
    it). The env, a policy and a batched reset and step on two threads then give the compiled
    run's numbers bit for bit."""
    import os
    import subprocess
    import sys

    script = tmp_path / "run.py"
    script.write_text(_PLAIN_PYTHON_RUN)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    results = {}
    for jit in ("0", "1"):
        env = dict(os.environ, NUMBA_DISABLE_JIT=jit,
                   PYTHONPATH=os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]))
        subprocess.run([sys.executable, str(script), str(tmp_path / f"{jit}.npy")], env=env,
                       check=True, cwd=tmp_path, timeout=600)
        results[jit] = np.load(tmp_path / f"{jit}.npy")
    assert results["0"].size > 1000 and np.isfinite(results["0"]).all()
    assert np.array_equal(results["0"], results["1"])


def test_a_collision_on_the_last_step_terminates_and_is_not_a_truncation():
    """An episode ends by collision (terminated) or by reaching max_steps without one
    (truncated), never both: body 0 drives straight at obstacle 0 and first hits it on step k;
    with max_steps = k, the env that collides on its last step is terminated and not truncated,
    while a twin env whose bodies stand still is truncated and not terminated."""
    free = make_config("formation_obstacles")
    n = free.n_agents
    sim = BatchSim(free, 1)
    sim.reset(seeded_rng(0))
    p, R = sim.p[0].copy(), np.tile(np.eye(3), (n, 1, 1))
    o = free.obstacles[0]
    p[0] = o[:3] + [o[3] + free.collision_radius + 0.125, 0.0, 0.0]  # 0.125 outside r
    act = np.zeros((2, n, 6))
    act[0, 0, 0] = -1.0  # full speed along -x, at the obstacle
    sim.reset(positions=p, rotations=R)
    while not sim.terminated[0]:
        sim.step(act[:1])
        assert not sim.truncated[0] and sim.t[0] < 100
    k = int(sim.t[0])
    assert k >= 2 and sim.hit[0, 0]  # not at once: steps without a collision come first

    sim = BatchSim(make_config("formation_obstacles", max_steps=k), 2)
    sim.reset(positions=p, rotations=R)
    for step in range(1, k + 1):
        sim.step(act)
        np.testing.assert_array_equal(sim.t, step)
        if step < k:
            assert not (sim.terminated | sim.truncated).any()
    assert sim.hit[0, 0] and not sim.hit[1].any()
    np.testing.assert_array_equal(sim.terminated, [True, False])
    np.testing.assert_array_equal(sim.truncated, [False, True])


def _forked_threaded_step(_):
    import warnings

    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        sim = BatchSim(make_config("crowd", n_agents=10), 4, threads=2)
        sim.reset([seeded_rng(s) for s in range(4)])
        sim.step(np.full((4, 10, 6), 0.3))
    return sim.p, sim.obs, [str(w.message) for w in seen]


def test_a_child_forked_after_openmp_threads_steps_on_one_thread_with_the_same_results():
    """GNU OpenMP aborts a child forked after its parent ran it ("fork() called from a process
    already using GNU OpenMP"), and a fork Pool then waits forever: such a child steps on one
    thread, says so once, and gets the threads' results bit for bit."""
    import multiprocessing
    import numba

    if numba.config.NUMBA_NUM_THREADS < 2 or not hasattr(os, "fork"):
        pytest.skip("needs two numba threads and fork")
    sim = BatchSim(make_config("crowd", n_agents=10), 4, threads=2)
    sim.reset([seeded_rng(s) for s in range(4)])
    sim.step(np.full((4, 10, 6), 0.3))
    if numba.threading_layer() != "omp":
        pytest.skip(f"numba's threading layer here is {numba.threading_layer()!r}, not omp")
    with multiprocessing.get_context("fork").Pool(1) as pool:
        p, obs, said = pool.map_async(_forked_threaded_step, [0]).get(timeout=240)[0]
    assert np.array_equal(p, sim.p) and np.array_equal(obs, sim.obs)
    assert len(said) == 1 and "forked after its parent started numba's OpenMP" in said[0]
