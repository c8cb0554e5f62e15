"""The ParallelEnv's contract: determinism, pickling, state/poses, reset options, infos against the
dense SPEC formulas (SPEC 2, 4, 6, 7), spaces, constraints, planarity, truncation."""
from __future__ import annotations

import copy
import math
import pickle

import cloudpickle
import numpy as np
import pytest
from gymnasium.utils import seeding

from envs import rigid_body_sync_v0
from envs.core.initial import sample_poses
from envs.core.metrics import sync_errors_dense
from envs.core.potentials import obstacle_distances, potential_shares

CASES = {
    "sync": dict(scenario="sync"),
    "mixed": dict(scenario="nonholonomic", constraints=[0, 1, 2, 1, 2]),
    "m2_line": dict(scenario="nonholonomic", constraints=2, graph="line", n_agents=4),
    "unicycle": dict(scenario="unicycle"),
    "formation_obstacles": dict(scenario="formation_obstacles", v_c=(0.2, 0.0, 0.1),
                                w_c=(0.0, 0.05, 0.1)),
    "crowd": dict(scenario="crowd", n_agents=10, reward_mode="progress", effort_weight=0.05),
    # obstacles among the start lattice, within sensing range
    "obstacles_near": dict(scenario="nonholonomic", constraints=0, sensing_radius=2.0,
                           obstacles={"centres": [[0.5, 0.5, 0.5], [-1.0, 1.0, 0.0]],
                                      "radii": [0.3, 0.4]}, v_max=2.0, reward_mode="global"),
}


def make(case, **extra):
    return rigid_body_sync_v0.parallel_env(**dict(CASES[case], **extra))


def random_actions(env, rng):
    return {a: rng.uniform(-1, 1, env.action_space(a).shape).astype(np.float32)
            for a in env.agents}


def rollout(env, steps, action_seed=0, seed=None):
    """``steps`` steps of seeded random actions, resetting (unseeded) when an episode ends.

    Yields ``(obs, rewards, terminations, truncations, infos)`` after each reset and step."""
    rng = np.random.default_rng(action_seed)
    obs, infos = env.reset(seed=seed)
    yield obs, None, None, None, infos
    for _ in range(steps):
        if not env.agents:
            obs, infos = env.reset()
            yield obs, None, None, None, infos
        yield env.step(random_actions(env, rng))


def record(env, steps, seed, action_seed=0):
    out = []
    for obs, rew, term, trunc, info in rollout(env, steps, action_seed, seed):
        p, R = env.poses()
        out.append((np.stack([obs[a] for a in env.possible_agents]), rew, term, trunc, info,
                    p, R))
    return out


def assert_identical(tr1, tr2):
    assert len(tr1) == len(tr2)
    for x, y in zip(tr1, tr2):
        assert np.array_equal(x[0], y[0])
        assert x[1:5] == y[1:5]
        assert np.array_equal(x[5], y[5]) and np.array_equal(x[6], y[6])


# ---------------------------------------------------------------------------- determinism
@pytest.mark.parametrize("case", list(CASES))
def test_same_seed_gives_the_same_trajectory_bit_for_bit(case):
    a = record(make(case), 200, seed=7)
    b = record(make(case), 200, seed=7)
    assert len(a) >= 201
    assert_identical(a, b)
    c = record(make(case), 5, seed=8)
    assert not np.array_equal(a[0][5], c[0][5])  # another seed, another start
    d = record(make(case), 5, seed=7, action_seed=1)
    assert not np.array_equal(a[2][5], d[2][5])  # other actions, other motion


def test_reset_without_seed_continues_the_seeded_rng():
    cfg = make("formation_obstacles").config
    rng = seeding.np_random(3)[0]
    first, second = sample_poses(cfg, rng), sample_poses(cfg, rng)
    env = make("formation_obstacles")
    env.reset(seed=3)
    assert all(np.array_equal(x, y) for x, y in zip(env.poses(), first))
    for _ in range(5):  # stepping consumes no randomness
        env.step({a: np.zeros(env.action_space(a).shape) for a in env.agents})
    env.reset()
    assert all(np.array_equal(x, y) for x, y in zip(env.poses(), second))
    env.reset(seed=3)  # and a seed starts the sequence again
    assert all(np.array_equal(x, y) for x, y in zip(env.poses(), first))


def test_an_unseeded_first_reset_is_random():
    starts = [make("sync").reset()[0]["body_0"] for _ in range(2)]
    assert not np.array_equal(*starts)


def test_threads_default_to_one_and_more_step_the_same_bits():
    """``threads`` (default 1; None: NUMBA_NUM_THREADS): a 70-body env on two threads, its bodies
    split between them, steps as on one, bit for bit; a bad count names the argument."""
    import numba

    kw = dict(scenario="crowd", n_agents=70, max_steps=12)
    assert rigid_body_sync_v0.parallel_env(**kw).unwrapped._sim.threads == 1
    assert rigid_body_sync_v0.parallel_env(threads=None, **kw).unwrapped._sim.threads == \
        numba.config.NUMBA_NUM_THREADS
    one = rigid_body_sync_v0.parallel_env(**kw)
    two = rigid_body_sync_v0.parallel_env(threads=2, **kw)
    assert two.unwrapped._sim._split
    assert_identical(record(one, 15, seed=2), record(two, 15, seed=2))
    aec = rigid_body_sync_v0.env(threads=2, **kw)
    assert aec.unwrapped._sim.threads == 2
    for bad in (0, 1.5, True, numba.config.NUMBA_NUM_THREADS + 1):
        with pytest.raises(ValueError, match="^rigid_body_sync_v0: threads must be an integer in"):
            rigid_body_sync_v0.parallel_env(threads=bad, **kw)


# ---------------------------------------------------------------------------- pickling
@pytest.mark.parametrize("dumps, loads", [(pickle.dumps, pickle.loads),
                                          (cloudpickle.dumps, cloudpickle.loads),
                                          (copy.deepcopy, lambda x: x)],
                         ids=["pickle", "cloudpickle", "deepcopy"])
@pytest.mark.parametrize("case", ["mixed", "formation_obstacles", "unicycle"])
def test_pickle_round_trip_mid_episode_continues_identically(case, dumps, loads):
    env = make(case, max_steps=60)
    rng = np.random.default_rng(0)
    env.reset(seed=5)
    for _ in range(20):
        env.step(random_actions(env, rng))
    clone = loads(dumps(env))
    assert clone is not env and clone.num_steps == env.num_steps == 20
    state = rng.bit_generator.state
    a = record_continue(env, rng, 80)
    rng.bit_generator.state = state
    b = record_continue(clone, rng, 80)
    assert_identical(a, b)


def record_continue(env, rng, steps):
    """Like :func:`record` but continuing the current episode, then unseeded resets."""
    out = []
    for _ in range(steps):
        if env.agents:
            obs, *rest = env.step(random_actions(env, rng))
        else:
            obs, info = env.reset()
            rest = [None, None, None, info]
        p, R = env.poses()
        out.append((np.stack([obs[a] for a in env.possible_agents]), *rest, p, R))
    return out


@pytest.mark.parametrize("clone", [lambda e: pickle.loads(pickle.dumps(e)), copy.deepcopy],
                         ids=["pickle", "deepcopy"])
def test_a_clone_reuses_the_compiled_step(clone):
    """Read-only flags survive pickling, so a clone (an SB3 worker) needs no new numba kernel."""
    env = make("formation_obstacles")
    env.reset(seed=0)
    env.step({a: np.zeros(env.action_space(a).shape) for a in env.agents})
    kernel = env.unwrapped._sim._kernels[0]
    compiled = len(kernel.signatures)
    assert compiled >= 1
    twin = clone(env)
    twin.step({a: np.zeros(twin.action_space(a).shape) for a in twin.agents})
    assert twin.unwrapped._sim._kernels[0] is kernel
    assert len(kernel.signatures) == compiled
    assert not twin.config.offsets.flags.writeable
    assert not twin.unwrapped.action_model.basis.flags.writeable


def test_pickled_aec_env_continues_identically():
    env = rigid_body_sync_v0.env("nonholonomic", max_steps=30)
    env.reset(seed=2)
    for i, agent in enumerate(env.agent_iter(13)):  # stop mid-cycle
        env.action_space(agent).seed(i)
        env.step(env.action_space(agent).sample())
    clone = pickle.loads(pickle.dumps(env))
    for e in (env, clone):
        trace = []
        for i, agent in enumerate(e.agent_iter()):
            obs, rew, term, trunc, _ = e.last()
            act = None if term or trunc else np.full(e.action_space(agent).shape, math.sin(i))
            e.step(act)
            trace.append((agent, obs.tobytes(), rew, term, trunc))
        e.trace = trace
    assert env.trace == clone.trace and len(env.trace) > 50


# ---------------------------------------------------------------------------- state, poses
@pytest.mark.parametrize("case", list(CASES))
def test_state_is_in_state_space_and_equals_the_poses(case):
    env = make(case, max_steps=30)
    n = env.config.n_agents
    for _ in rollout(env, 40, seed=1):
        s = env.state()
        p, R = env.poses()
        assert s.dtype == np.float32 and s.shape == env.state_space.shape == (12 * n,)
        assert env.state_space.contains(s)
        assert np.array_equal(s, np.concatenate([p.ravel(), R.ravel()]).astype(np.float32))


def test_the_space_dicts_are_read_only_views_of_the_per_agent_spaces():
    """PettingZoo's ``observation_spaces``/``action_spaces`` attributes, for code that reads them:
    every agent, the very spaces ``observation_space(agent)``/``action_space(agent)`` return."""
    env = make("mixed")
    for spaces_of, space in ((env.observation_spaces, env.observation_space),
                             (env.action_spaces, env.action_space)):
        assert list(spaces_of) == env.possible_agents
        assert all(spaces_of[a] is space(a) for a in env.possible_agents)
        with pytest.raises(TypeError):
            spaces_of["body_0"] = None


def test_poses_and_twists_are_copies():
    env, twin = make("mixed"), make("mixed")
    for e in (env, twin):
        e.reset(seed=0)
        e.step({a: np.full(e.action_space(a).shape, 0.5) for a in e.agents})
    p, R = env.poses()
    tw = env.twists
    p[:] = 1e3
    R[:] = 0.0
    tw[:] = 7.0
    assert all(np.array_equal(x, y) for x, y in zip(env.poses(), twin.poses()))
    assert np.array_equal(env.twists, twin.twists)
    acts = {a: np.full(env.action_space(a).shape, -0.3) for a in env.agents}
    o1, o2 = env.step(acts)[0], twin.step(acts)[0]
    assert all(np.array_equal(o1[a], o2[a]) for a in o1)


@pytest.mark.parametrize("case", ["sync", "mixed", "unicycle", "formation_obstacles"])
def test_reset_options_start_exactly_there(case):
    donor, env = make(case), make(case)
    obs_d, info_d = donor.reset(seed=11)
    p, R = donor.poses()
    obs, info = env.reset(seed=99, options={"positions": p.tolist(), "rotations": R})
    p2, R2 = env.poses()
    assert np.array_equal(p, p2) and np.array_equal(R, R2)
    assert all(np.array_equal(obs[a], obs_d[a]) for a in obs) and info == info_d
    assert env.num_steps == 0 and env.agents == env.possible_agents
    # one of the two given: it is used exactly, the other is sampled
    env.reset(seed=99, options={"positions": p})
    assert np.array_equal(env.poses()[0], p) and not np.array_equal(env.poses()[1], R)
    env.reset(seed=99, options={"rotations": R})
    assert np.array_equal(env.poses()[1], R) and not np.array_equal(env.poses()[0], p)
    # the given arrays are copied, not kept
    p[:] = 0.0
    assert not np.array_equal(env.poses()[0], p)


@pytest.mark.parametrize("scenario, overrides", [
    ("formation_obstacles", dict(n_agents=40, init_radius=0.9, formation_spacing=0.6,
                                 obstacles=[])),  # a random ring rarely (if ever) fits
    ("formation_obstacles", dict(obstacles=[(5.0, 0.0, 0.0, 1.0)], init="ring", init_radius=5.0,
                                 init_jitter=0.1)),  # a sphere on the ring
    ("unicycle", dict(init_attitude=1.0))])  # planar
def test_given_positions_alone_draw_only_the_rotations(scenario, overrides):
    """A reset given only its positions checks those and draws nothing but the rotations
    (envs.core.initial.sample_rotations, from the env's seeded generator): never the random
    positions it would throw away, which here are often invalid."""
    from envs.core.batch import seeded_rng
    from envs.core.initial import sample_rotations

    env = rigid_body_sync_v0.parallel_env(scenario, **overrides)
    n = len(env.possible_agents)
    P = np.array([[2.0 * i, 30.0, 0.0] for i in range(n)])
    env.reset(seed=5, options={"positions": P})
    p, R = env.poses()
    assert np.array_equal(p, P)
    assert np.array_equal(R, sample_rotations(env.unwrapped.config, [seeded_rng(5)])[0])
    assert np.allclose(np.einsum("nji,njk->nik", R, R), np.eye(3), atol=1e-12)
    if env.unwrapped.config.planar:
        assert np.all(R[:, 2, 2] == 1.0) and np.all(R[:, :2, 2] == 0.0)
    # a bad one is refused before any draw: the state and the generator are as they were
    bad = P.copy()
    bad[1, 0] = np.nan
    state = env.unwrapped.np_random.bit_generator.state
    with pytest.raises(ValueError, match="'positions' of body_1"):
        env.reset(options={"positions": bad})
    assert env.unwrapped.np_random.bit_generator.state == state
    assert all(np.array_equal(a, b) for a, b in zip(env.poses(), (p, R)))


# ---------------------------------------------------------------------------- infos
INFO_KEYS = {"position_error", "attitude_error", "min_clearance", "collisions", "potential",
             "potential_share", "synchronized"}


def dense_shares(cfg, p, R):
    return potential_shares(p, R, cfg.offsets, cfg.graph.weights, r=cfg.collision_radius,
                            R_avoid=cfg.avoidance_radius, centres=cfg.obstacle_centres,
                            radii=cfg.obstacle_radii, c_att=cfg.c_att, collisions=cfg.collisions,
                            u_cap=cfg.u_cap)


def dense_clearance(cfg, p):
    """``min(d) - r`` over obstacle surfaces and, when bodies can collide, other bodies, capped at
    ``S - r`` (SPEC 7), and whether an obstacle decides it."""
    n = cfg.n_agents
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    d[np.arange(n), np.arange(n)] = np.inf
    gaps = [np.full(n, cfg.sensing_radius), d.min(axis=1) if cfg.collisions else np.full(n, np.inf)]
    if len(cfg.obstacles):
        gaps.append(obstacle_distances(p, cfg.obstacle_centres, cfg.obstacle_radii).min(axis=1))
    gaps = np.array(gaps)
    return gaps.min(axis=0) - cfg.collision_radius, np.argmin(gaps, axis=0) == 2


def dense_hits(cfg, p):
    r, n = cfg.collision_radius, cfg.n_agents
    hit = np.zeros(n, bool)
    if cfg.collisions:
        d = np.linalg.norm(p[:, None] - p[None], axis=-1)
        d[np.arange(n), np.arange(n)] = np.inf
        hit |= d.min(axis=1) <= r
    if len(cfg.obstacles):
        hit |= (obstacle_distances(p, cfg.obstacle_centres, cfg.obstacle_radii) <= r).any(axis=1)
    return hit


@pytest.mark.parametrize("case", list(CASES))
def test_infos_agree_with_the_dense_formulas(case):
    env = make(case, max_steps=40)
    cfg = env.config
    agents = env.possible_agents
    obstacle_decided = 0
    for obs, rew, term, trunc, info in rollout(env, 60, seed=4):
        p, R = env.poses()
        assert set(info) == set(agents)
        for a in agents:
            assert set(info[a]) == INFO_KEYS
            assert type(info[a]["synchronized"]) is bool and type(info[a]["collisions"]) is int
        shares = np.array([info[a]["potential_share"] for a in agents])
        glob = info[agents[0]]
        for key in ("position_error", "attitude_error", "potential", "collisions",
                    "synchronized"):
            assert all(info[a][key] == glob[key] for a in agents), key
        # V_c = sum_i V_i (SPEC 6), each share the dense reference with U capped at u_cap
        np.testing.assert_allclose(glob["potential"], shares.sum(), rtol=1e-12)
        np.testing.assert_allclose(shares, dense_shares(cfg, p, R), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(glob["potential"], dense_shares(cfg, p, R).sum(), rtol=1e-10)
        # e_p, e_R (SPEC 7) on the poses
        e_p, e_R = sync_errors_dense(p, R, cfg.offsets)
        np.testing.assert_allclose(glob["position_error"], e_p, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(glob["attitude_error"], e_R, rtol=1e-7, atol=1e-7)
        assert glob["synchronized"] == (glob["position_error"] < cfg.eps_p
                                        and glob["attitude_error"] < cfg.eps_R)
        clear = np.array([info[a]["min_clearance"] for a in agents])
        ref, by_obstacle = dense_clearance(cfg, p)
        np.testing.assert_allclose(clear, ref, rtol=1e-12, atol=1e-12)
        obstacle_decided += by_obstacle.sum()
        # collisions so far: an episode ends at its first, so it is the bodies hit now
        assert glob["collisions"] == dense_hits(cfg, p).sum()
        if term is not None:
            assert all(term.values()) == bool(dense_hits(cfg, p).any())
    if case == "obstacles_near":
        assert obstacle_decided > 0  # the obstacle branch of the clearance was exercised


def test_synchronized_formation_reports_zero_errors():
    env = make("formation_obstacles")
    cfg = env.config
    n = cfg.n_agents
    centre = np.array([0.0, 0.0, 3.0])  # above the obstacles, which sit in z = 0
    p = centre - cfg.offsets
    R = np.tile(np.eye(3), (n, 1, 1))
    _, info = env.reset(options={"positions": p, "rotations": R})
    i = info["body_0"]
    assert i["synchronized"] and i["position_error"] < 1e-12 and i["attitude_error"] == 0.0
    assert i["potential"] < 1e-24 and i["collisions"] == 0
    # moving everyone rigidly together keeps it synchronized
    _, rew, *_, info = env.step({a: np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0]) for a in env.agents})
    assert info["body_0"]["synchronized"]
    assert all(abs(r) < 1e-20 for r in rew.values())


@pytest.mark.parametrize("mode", ["potential", "progress", "global", "log_progress"])
def test_rewards_follow_the_documented_mode(mode):
    """``envs/core/batch.py``'s reward of each mode, from the shares and twists (SPEC 6)."""
    env = make("formation_obstacles", reward_mode=mode, effort_weight=0.3, reward_scale=1.7,
               max_steps=25)
    cfg = env.config
    agents = env.possible_agents
    prev = None
    for obs, rew, term, trunc, info in rollout(env, 40, seed=2):
        V = np.array([info[a]["potential_share"] for a in agents])
        if rew is not None:
            tw = env.twists
            effort = (tw ** 2).sum(axis=1) * cfg.dt
            hit = dense_hits(cfg, env.poses()[0])
            if mode == "potential":
                exp = -cfg.reward_scale * V * cfg.dt - cfg.effort_weight * effort
            elif mode == "progress":
                exp = cfg.reward_scale * (prev - V) - cfg.effort_weight * effort
            elif mode == "log_progress":
                c = cfg.log_progress_c
                exp = cfg.reward_scale * (np.log(prev + c) - np.log(V + c)) \
                    - cfg.effort_weight * effort
            else:
                exp = np.full(len(V), -np.mean(cfg.reward_scale * V * cfg.dt
                                               + cfg.effort_weight * effort
                                               + cfg.collision_penalty * hit))
            if mode != "global":
                exp = exp - cfg.collision_penalty * hit
            np.testing.assert_allclose([rew[a] for a in agents], exp, rtol=1e-12, atol=1e-15)
        prev = V


# ---------------------------------------------------------------------------- spaces, actions
@pytest.mark.parametrize("case", list(CASES))
def test_observations_are_in_the_observation_space(case):
    env = make(case, max_steps=50)
    layout = env.unwrapped.obs_layout
    for obs, *_ in rollout(env, 120, seed=6):
        for a in env.possible_agents:
            space = env.observation_space(a)
            assert obs[a].dtype == np.float32 and obs[a].shape == space.shape == (layout.size,)
            assert space.contains(obs[a]), (a, obs[a])


def test_the_layout_refuses_observations_of_another_width_by_name():
    """layout.get slices by offsets, so another env's observation (more nearby slots) would be
    read as wrong fields: it is refused, naming the width expected; a dict gets a hint."""
    from envs import rigid_body_sync_v0

    small = rigid_body_sync_v0.parallel_env("crowd", n_nearby=4)
    big = rigid_body_sync_v0.parallel_env("crowd")
    obs, _ = big.reset(seed=0)
    layout = small.unwrapped.obs_layout
    stacked = np.stack(list(obs.values()))
    assert layout.size < stacked.shape[-1]
    with pytest.raises(ValueError, match=rf"must have {layout.size} entries .*got shape "
                                         rf"\(16, {stacked.shape[-1]}\)"):
        layout.get(stacked, "nearby", "position")
    with pytest.raises(ValueError, match="stack its values"):
        big.unwrapped.obs_layout.get(obs, "nearby", "position")
    assert big.unwrapped.obs_layout.get(stacked, "nearby", "mask").shape == (16, 12, 1)


@pytest.mark.parametrize("overrides, sizes", [
    (dict(scenario="sync"), [6, 6, 6, 6]),
    (dict(scenario="nonholonomic"), [5] * 5),
    (dict(scenario="nonholonomic", constraints=2), [4] * 5),
    (dict(scenario="nonholonomic", constraints=[0, 1, 2, 2, 1]), [6, 5, 4, 4, 5]),
    (dict(scenario="unicycle"), [2] * 5),
])
def test_action_spaces_have_the_allowed_sizes(overrides, sizes):
    """``3 - m_i`` linear then 3 angular coefficients; planar: speed and yaw rate (SPEC 4)."""
    env = rigid_body_sync_v0.parallel_env(**overrides)
    for a, k in zip(env.possible_agents, sizes):
        sp = env.action_space(a)
        assert sp.shape == (k,) and sp.dtype == np.float32
        assert np.all(sp.low == -1) and np.all(sp.high == 1)
        assert env.action_space(a) is sp


@pytest.mark.parametrize("case", ["mixed", "m2_line", "unicycle", "sync"])
def test_constraints_are_never_violated(case):
    """``q^T v == 0`` exactly for every forbidden direction, every step (SPEC 4, 7)."""
    env = make(case, max_steps=100)
    am = env.unwrapped.action_model
    rng = np.random.default_rng(3)
    env.reset(seed=0)
    worst = 0.0
    for _ in range(150):
        if not env.agents:
            env.reset()
        acts = {a: 3.0 * rng.uniform(-1, 1, env.action_space(a).shape) for a in env.agents}
        env.step(acts)
        tw = env.twists
        qv = np.einsum("nkl,nk->nl", am.forbidden, tw[:, :3])
        worst = max(worst, np.abs(qv).max())
        # the twist is the decoded action (SPEC 4): v = v_max Q_perp a_lin, w = w_max a_ang
        padded = np.zeros((len(acts), 6))
        for i, a in enumerate(env.possible_agents):
            padded[i, : len(acts[a])] = acts[a]
        np.testing.assert_allclose(tw, am.decode(padded), rtol=1e-15, atol=0)
    assert worst == 0.0
    if am.planar:
        assert np.all(tw[:, 1:5] == 0)


def test_planar_stays_planar():
    """Unicycles keep ``z = 0`` and rotate about ``z`` only, exactly, for many steps (SPEC 4)."""
    env = make("unicycle", max_steps=400)
    rng = np.random.default_rng(1)
    env.reset(seed=1)
    for _ in range(400):
        env.step(random_actions(env, rng))
        p, R = env.poses()
        assert np.all(p[:, 2] == 0.0)
        assert np.all(R[:, 2, :2] == 0.0) and np.all(R[:, :2, 2] == 0.0)
        assert np.all(R[:, 2, 2] == 1.0)
    assert env.agents == []  # truncated after exactly 400 steps
    np.testing.assert_allclose(np.einsum("nji,njk->nik", R, R), np.tile(np.eye(3), (5, 1, 1)),
                               atol=1e-13)


@pytest.mark.parametrize("horizon", [dict(max_steps=7), dict(max_cycles=7)])
def test_truncation_exactly_at_max_steps(horizon):
    env = make("mixed", **horizon)
    assert env.config.max_steps == 7
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    for t in range(1, 8):
        assert env.agents == env.possible_agents
        _, _, term, trunc, _ = env.step(random_actions(env, rng))
        assert env.num_steps == t
        assert not any(term.values())
        assert all(trunc.values()) == (t == 7) and len(set(trunc.values())) == 1
    assert env.agents == []
    with pytest.raises(ValueError, match="call reset"):
        env.step({})
    env.reset()
    assert env.agents == env.possible_agents and env.num_steps == 0


def test_min_clearance_ignores_bodies_that_cannot_collide():
    """With collisions off (rendezvous) coincident bodies are no obstacle: clearance stays at its
    cap; with collisions on it is the distance to the nearest body minus r."""
    base = dict(n_agents=2, graph="complete", max_steps=5)
    p = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0]])
    R = np.tile(np.eye(3), (2, 1, 1))
    off = rigid_body_sync_v0.parallel_env("sync", **base, collisions=False, graph_weight=1.0)
    _, infos = off.reset(options={"positions": p, "rotations": R})
    cfg = off.unwrapped.config
    assert infos["body_0"]["min_clearance"] == pytest.approx(cfg.sensing_radius
                                                             - cfg.collision_radius)
    on = rigid_body_sync_v0.parallel_env("sync", **base, collisions=True,
                                         offsets=[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    _, infos = on.reset(options={"positions": p, "rotations": R})
    assert infos["body_0"]["min_clearance"] == pytest.approx(0.5 - cfg.collision_radius)


def test_each_agent_has_its_own_space_objects_equal_to_a_fresh_box():
    """The spaces are shallow copies of one Box a size (Box's checks cost 47 us a body): each
    agent's is its own object, with its own generator, equal to a Box built for it."""
    from gymnasium import spaces

    from envs import rigid_body_sync_v0

    env = rigid_body_sync_v0.parallel_env("nonholonomic", constraints=[0, 1, 2, 1, 0])
    agents = env.possible_agents
    for get in (env.observation_space, env.action_space):
        assert len({id(get(a)) for a in agents}) == len(agents)
        with pytest.raises(ValueError, match="read-only"):  # shared bounds: not edited in place
            get(agents[0]).low[0] = 123.0
    for i, a in enumerate(agents):
        k = env.unwrapped.action_model.sizes[i]
        assert env.action_space(a) == spaces.Box(-1.0, 1.0, (k,), dtype=np.float32)
    # two of one size seeded alike draw alike, one after the other: one shared generator
    # would give the second the first's next draw
    for i, j in ((0, 4), (1, 3)):
        env.action_space(agents[i]).seed(7)
        env.action_space(agents[j]).seed(7)
        assert np.array_equal(env.action_space(agents[i]).sample(),
                              env.action_space(agents[j]).sample())


def test_reset_observations_are_the_callers_own_and_render_fps_is_at_least_one():
    """reset's observations are copies (a view of the sim's buffer would change at the next
    step); a step longer than 2 s still gives a render_fps of at least 1 (1 / dt rounds to 0)."""
    env = rigid_body_sync_v0.parallel_env("sync")
    obs, _ = env.reset(seed=0)
    kept = {a: o.copy() for a, o in obs.items()}
    env.step({a: np.full(env.action_space(a).shape, 0.5, np.float32) for a in env.agents})
    for a in obs:
        assert np.array_equal(obs[a], kept[a])
    assert rigid_body_sync_v0.parallel_env("sync", dt=3.0).metadata["render_fps"] == 1
