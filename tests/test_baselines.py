"""The scripted baselines (SPEC 5) on their scenarios, through the public ParallelEnv API.

Each rollout also checks that every action lies in its agent's action space and that no
constraint is violated (SPEC 4, 7). Seeds are fixed; where a controller is known to fail for some
starts (SPEC 5.2's twisted attitude equilibria) the test asserts the majority and the failure mode.
"""
from __future__ import annotations

import numpy as np
import pytest

import baselines
from baselines.base import consensus_term, local_disagreement, steering
from baselines.nonholonomic import graph_diameter
from envs import rigid_body_sync_v0
from envs.core.constraints import ActionModel
from envs.core.potentials import position_gradient
from envs.core.so3 import exp_so3, random_rotations, sk


def rollout(policy_name, scenario, seed, gains=None, options=None, **overrides):
    """Run one episode; return per-step arrays (index 0 = after reset) and the env."""
    env = rigid_body_sync_v0.parallel_env(scenario, **overrides)
    pol = baselines.make(policy_name, env, **(gains or {}))
    obs, infos = env.reset(seed=seed, options=options)
    am = env.unwrapped.action_model
    keys = ("position_error", "attitude_error", "potential", "collisions", "synchronized")
    log = {k: [infos["body_0"][k]] for k in keys}
    log["max_speed"] = [0.0]
    violation = 0.0
    while env.agents:
        actions = pol.act(obs, infos)
        assert set(actions) == set(env.agents)
        for a, act in actions.items():
            assert env.action_space(a).contains(act), (policy_name, a, act)
        obs, _, term, _, infos = env.step(actions)
        tw = env.unwrapped.twists
        violation = max(violation, float(np.abs(np.einsum("nkl,nk->nl", am.forbidden,
                                                          tw[:, :3])).max()))
        for k in keys:
            log[k].append(infos["body_0"][k])
        log["max_speed"].append(float(np.linalg.norm(tw[:, :3], axis=1).max()))
    out = {k: np.asarray(v) for k, v in log.items()}
    out["violation"] = violation
    out["dt"] = env.unwrapped.config.dt
    out["config"] = env.unwrapped.config
    return out


def settle_index(flags) -> int | None:
    """First step from which ``flags`` stays true to the end (None if false at the end)."""
    flags = np.asarray(flags, dtype=bool)
    if not flags[-1]:
        return None
    bad = np.flatnonzero(~flags)
    return int(bad[-1] + 1) if len(bad) else 0


def world_state(scenario, seed, **overrides):
    """A reset env with its observations stacked (n, D) and its hidden poses (test-side only)."""
    env = rigid_body_sync_v0.parallel_env(scenario, **overrides)
    obs, infos = env.reset(seed=seed)
    ob = np.stack([obs[a] for a in env.possible_agents])
    p, R = env.unwrapped.poses()
    return env, ob, infos, p, R


# ------------------------------------------------------------------ the laws, against world-frame
# formulas written straight from SPEC 5 on the hidden poses (float32 observations: rtol 1e-5)
def test_passivity_law_matches_spec_5_1_in_the_world_frame():
    env, ob, infos, p, R = world_state("sync", 5, v_c=(0.3, -0.2, 0.1), w_c=(0.0, 0.1, -0.2))
    cfg = env.unwrapped.config
    W = cfg.graph.weights
    pol = baselines.make("passivity", env, k_p=0.7, k_e=1.3)
    tw = pol.twists(ob.astype(float), infos)
    pull = np.einsum("ij,ijk->ik", W, p[None] - p[:, None])
    v = np.einsum("ikl,k->il", R, cfg.v_c) + 0.7 * np.einsum("ikl,ik->il", R, pull)
    w = cfg.w_c + 1.3 * np.einsum("ij,ijk->ik", W, sk(np.einsum("ikl,jkm->ijlm", R, R)))
    np.testing.assert_allclose(tw, np.hstack([v, w]), rtol=1e-5, atol=1e-6)


def test_nonholonomic_step1_matches_spec_5_2():
    env, ob, infos, p, R = world_state("nonholonomic", 2, constraints=[0, 1, 2, 1, 2])
    cfg, am = env.unwrapped.config, env.unwrapped.action_model
    W = cfg.graph.weights
    pol = baselines.make("nonholonomic", env, k_p=0.8, k_w=1.5)
    tw = pol.twists(ob.astype(float), infos)  # e_p is far above the switch: step 1
    a = np.einsum("ikl,ik->il", R, np.einsum("ij,ijk->ik", W, p[:, None] - p[None]))
    u = -a
    np.testing.assert_allclose(tw[:, :3], -0.8 * np.einsum("nij,nj->ni", am.projector, a),
                               rtol=1e-5, atol=1e-6)
    for i in range(cfg.n_agents):
        m = cfg.constraints[i]
        q = np.eye(3)[0] if m == 2 else am.projector[i] @ u[i] / np.linalg.norm(
            am.projector[i] @ u[i])
        # the seed's form: k_w sk(exp(hat(beta))), axis q x u/|q x u|, angle acos(q.u/|u|)
        axis = np.cross(q, u[i])
        angle = np.arccos(np.clip(q @ u[i] / np.linalg.norm(u[i]), -1, 1))
        beta = axis / max(np.linalg.norm(axis), 1e-300) * angle
        np.testing.assert_allclose(tw[i, 3:], 1.5 * sk(exp_so3(beta)), rtol=1e-5, atol=1e-6)


def test_steering_guards_and_antiparallel():
    am = ActionModel.build([2, 1, 1, 0], planar=False, v_max=1.0, w_max=1.0)
    u = np.array([[-1.0, 0, 0], [0.0, 2.0, 0], [0.0, 0, 0], [0.3, -0.2, 0.5]])
    w = steering(am, u)
    np.testing.assert_array_equal(w[0], 0.0)  # m = 2, u antiparallel to the nose: back up
    np.testing.assert_allclose(w[1], [0, 0, 1])  # u exactly forbidden: turn the nose towards it
    np.testing.assert_array_equal(w[2], 0.0)  # |u| = 0: no rotation
    np.testing.assert_allclose(w[3], 0.0, atol=1e-15)  # m = 0: already aligned


def test_nonholonomic_step2_is_attitude_consensus_at_rest():
    env, ob, infos, p, R = world_state("nonholonomic", 1)
    W = env.unwrapped.config.graph.weights
    pol = baselines.make("nonholonomic", env, k_w=0.9)
    tw = pol.twists(ob.astype(float), {"position_error": 0.0})  # oracle says: step 2
    np.testing.assert_array_equal(tw[:, :3], 0.0)
    w = 0.9 * np.einsum("ij,ijk->ik", W, sk(np.einsum("ikl,jkm->ijlm", R, R)))
    np.testing.assert_allclose(tw[:, 3:], w, rtol=1e-5, atol=1e-6)


def test_unicycle_law_matches_spec_5_3_in_the_world_frame():
    env, ob, infos, p, R = world_state("unicycle", 4)
    W = env.unwrapped.config.graph.weights
    tw = baselines.make("unicycle", env).twists(ob.astype(float), infos)
    delta = np.einsum("ij,ijk->ik", W, p[:, None] - p[None])[:, :2]
    theta = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    heading = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    sgn = np.where((delta * heading).sum(1) >= 0, 1.0, -1.0)  # the Fix: +1 or -1, never 0
    v = -sgn * np.linalg.norm(delta, axis=1)
    err = np.angle(np.exp(1j * (theta - np.arctan2(delta[:, 1], delta[:, 0]))))  # (-pi, pi]
    np.testing.assert_allclose(tw[:, 0], v, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(tw[:, 5], -err, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(tw[:, 1:5], 0.0)
    assert np.all(tw[:, 0] * (delta * heading).sum(1) <= 0)  # always towards the neighbours


def test_unicycle_turns_by_minus_pi_with_its_neighbour_dead_ahead():
    """SPEC 5.3 wraps theta_i - theta_nh_i to (-pi, pi] and negates it: w in [-pi, pi), so a
    neighbour straight ahead (a_x < 0, a_y = +-0 or so small that atan2 rounds to +-pi) gives
    w = -pi, never +pi. The sum over neighbour slots turns an offset of -0.0 into +0.0, so
    a_y = -offset_y is -0.0 for both zeros; an offset of -5e-324 gives a_y = +5e-324, whose
    bearing rounds to +pi: the case the wrap exists for (asserted to occur)."""
    env = rigid_body_sync_v0.parallel_env("unicycle", n_agents=2, graph="complete", w_max=4.0)
    obs, _ = env.reset(options={"positions": np.array([[0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]),
                                "rotations": np.tile(np.eye(3), (2, 1, 1))})
    L = env.unwrapped.obs_layout
    ob = np.stack([obs[a] for a in env.possible_agents]).astype(float)
    policy = baselines.make("unicycle", env)
    bearings = set()
    tiny = np.nextafter(0.0, 1.0)  # the least subnormal, 5e-324
    for y in (0.0, -0.0, tiny, -tiny):
        L.get(ob, "neighbours", "offset")[1, 0, 1] = y  # a view of ob
        a = -consensus_term(L, ob)[1]
        bearings.add(float(np.arctan2(a[1], a[0])))
        tw = policy.twists(ob)
        assert tw[1, 5] == -np.pi and tw[1, 0] == 1.0, (y, tw[1])  # forward, towards body 0
        assert np.all((-np.pi <= tw[:, 5]) & (tw[:, 5] < np.pi))
    assert bearings == {np.pi, -np.pi}  # both roundings of dead ahead were exercised


def test_unicycle_sign_is_plus_one_with_its_neighbour_exactly_abeam():
    """SPEC 5.3's sign Fix: sgn(x) = +1 for x >= 0, so a neighbour exactly abeam
    (delta_i . h_i = a_x = 0) gives v_i = -k_p |delta_i| (never +k_p |delta_i|, nor 0), and
    w_i = k_w atan2(a_y, a_x) = -+pi/2 turns the heading onto the line of delta_i."""
    env = rigid_body_sync_v0.parallel_env("unicycle", n_agents=2, graph="complete")
    obs, _ = env.reset(options={"positions": np.array([[0.0, 0.7, 0.0], [0.0, 0.0, 0.0]]),
                                "rotations": np.tile(np.eye(3), (2, 1, 1))})
    L = env.unwrapped.obs_layout
    ob = np.stack([obs[a] for a in env.possible_agents]).astype(float)
    off = L.get(ob, "neighbours", "offset")[:, 0]
    np.testing.assert_array_equal(off[:, 0], 0.0)  # exactly abeam: delta_i . h_i = 0
    assert np.abs(off[:, 1]).min() > 0.5
    tw = baselines.make("unicycle", env, k_p=0.8, k_w=0.5).twists(ob)
    np.testing.assert_allclose(tw[:, 0], -0.8 * np.abs(off[:, 1]), rtol=1e-15)
    np.testing.assert_allclose(tw[:, 5], 0.5 * np.arctan2(-off[:, 1], 0.0), rtol=1e-15)
    np.testing.assert_array_equal(tw[:, 1:5], 0.0)


def _near_obstacle_and_body(**overrides):
    """``formation_obstacles`` with body 0 inside R of obstacle 0's surface and body 1 inside
    R of body 0: ``(env, cfg, p, R, ob, infos)``."""
    env = rigid_body_sync_v0.parallel_env("formation_obstacles", **overrides)
    cfg = env.unwrapped.config
    o, rho = cfg.obstacle_centres[0], cfg.obstacle_radii[0]
    p = np.array([[6.0 * np.cos(a), 6.0 * np.sin(a), 0.0] for a in np.arange(6) * np.pi / 3])
    p[0] = o + np.array([0.0, 0.0, rho + 0.45])
    p[1] = p[0] + np.array([0.3, 0.2, 0.1])
    R = random_rotations(np.random.default_rng(1), 6, np.pi / 4)
    obs, infos = env.reset(options={"positions": p, "rotations": R})
    ob = np.stack([obs[a] for a in env.possible_agents]).astype(float)
    return env, cfg, p, R, ob, infos


def test_avoidance_law_is_minus_half_k_times_the_gradient_of_Vc():
    """SPEC 5.4 with v_c = 0: v_i = -(k/2) R_i^T grad_{p_i} V_c, in a state where body-body and
    obstacle repulsion both act."""
    env, cfg, p, R, ob, infos = _near_obstacle_and_body()
    tw = baselines.make("avoidance", env, k=0.6).twists(ob, infos)
    grad = position_gradient(p, cfg.offsets, cfg.graph.weights, r=cfg.collision_radius,
                             R_avoid=cfg.avoidance_radius, centres=cfg.obstacle_centres,
                             radii=cfg.obstacle_radii)
    consensus_only = position_gradient(p, cfg.offsets, cfg.graph.weights,
                                       r=cfg.collision_radius, R_avoid=cfg.avoidance_radius,
                                       collisions=False)
    assert np.linalg.norm(grad - consensus_only, axis=1)[:2].min() > 0.1  # repulsion acts
    np.testing.assert_allclose(tw[:, :3], -0.3 * np.einsum("ikl,ik->il", R, grad),
                               rtol=1e-5, atol=1e-5)


def test_avoidance_has_no_body_repulsion_when_collisions_are_off():
    """SPEC 5.4 / 6 with collisions=False: V_c has no body-body term, so v_i =
    -(k/2) R_i^T grad V_c holds with consensus and obstacle terms only, even with a body inside
    R of another and shown in its ``nearby`` slots."""
    env, cfg, p, R, ob, infos = _near_obstacle_and_body(collisions=False)
    L = env.unwrapped.obs_layout
    assert L.get(ob, "nearby", "mask")[:2, 0, 0].tolist() == [1.0, 1.0]  # each sees the other
    tw = baselines.make("avoidance", env, k=0.6).twists(ob, infos)
    kw = {"r": cfg.collision_radius, "R_avoid": cfg.avoidance_radius,
          "centres": cfg.obstacle_centres, "radii": cfg.obstacle_radii}
    grad = position_gradient(p, cfg.offsets, cfg.graph.weights, collisions=False, **kw)
    with_bodies = position_gradient(p, cfg.offsets, cfg.graph.weights, **kw)
    assert np.linalg.norm(with_bodies - grad, axis=1)[:2].min() > 0.1  # would repel if on
    np.testing.assert_allclose(tw[:, :3], -0.3 * np.einsum("ikl,ik->il", R, grad),
                               rtol=1e-5, atol=1e-5)


def test_avoidance_angular_velocity_is_w_c_plus_attitude_consensus():
    """SPEC 5.4: w_i = w_c + k_e sum_j w_ij sk(R_i^T R_j), with a reference w_c != 0."""
    w_c = (0.3, -0.2, 0.25)
    env, ob, infos, _, R = world_state("formation_obstacles", 2, w_c=w_c)
    W = env.unwrapped.config.graph.weights
    tw = baselines.make("avoidance", env, k_e=1.7).twists(ob.astype(float), infos)
    w = np.asarray(w_c) + 1.7 * np.einsum("ij,ijk->ik", W, sk(np.einsum("ikl,jkm->ijlm", R, R)))
    np.testing.assert_allclose(tw[:, 3:], w, rtol=1e-5, atol=1e-6)


# ------------------------------------------------------------------ SPEC 5.1
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_passivity_synchronizes_positions_and_attitudes_on_sync(seed):
    r = rollout("passivity", "sync", seed)
    assert r["position_error"][0] > r["config"].eps_p  # not synchronized from the start
    assert r["synchronized"][-1], (r["position_error"][-1], r["attitude_error"][-1])
    assert settle_index(r["synchronized"]) is not None


# ------------------------------------------------------------------ SPEC 5.2
NONHOLONOMIC_SEEDS = range(12)
# Fewest successes of 12 accepted. Over seeds 0-49 (docs/BASELINES.md): oracle 46/50 (m = 1),
# 40/50 (m = 2); local 48/50 (m = 1), 34/50 (m = 2). The oracle must win a majority; the local
# switch at m = 2 (68 %) only a third, so that the assertion does not hinge on one chaotic start.
NONHOLONOMIC_MIN_WINS = {"nonholonomic": 7, "nonholonomic_local": 4}


@pytest.mark.parametrize("policy", ["nonholonomic", "nonholonomic_local"])
@pytest.mark.parametrize("m", [1, 2])
def test_nonholonomic_positions_converge_then_attitudes(policy, m):
    wins = 0
    for seed in NONHOLONOMIC_SEEDS:
        r = rollout(policy, "nonholonomic", seed, constraints=m)
        cfg = r["config"]
        eps_p, eps_R = cfg.eps_p, cfg.eps_R
        assert r["violation"] == 0.0
        # step 1 always brings positions together, and step 2 (v = 0) keeps them there
        assert r["position_error"][0] > eps_p
        t_p = settle_index(r["position_error"] < eps_p)
        assert t_p is not None, (seed, r["position_error"][-1])
        t_R = settle_index(r["attitude_error"] < eps_R)
        if t_R is None:
            # the documented failure (SPEC 5.2): a twisted equilibrium, positions synchronized
            assert r["attitude_error"][-1] > 1.0, (seed, r["attitude_error"][-1])
            assert np.ptp(r["attitude_error"][-20:]) < 1e-3  # stalled, not merely slow
            continue
        wins += 1
        assert t_p < t_R, (seed, t_p, t_R)  # positions first, then attitudes
        assert r["synchronized"][-1]
    assert wins >= NONHOLONOMIC_MIN_WINS[policy], f"{policy}, m = {m}: {wins} of 12 synchronized"


def test_local_switch_defaults_bound_the_final_position_error():
    env = rigid_body_sync_v0.parallel_env("nonholonomic")
    pol = baselines.make("nonholonomic_local", env)
    cfg = env.unwrapped.config
    assert graph_diameter(cfg.graph) == 2  # 5-ring
    assert pol.switch.off * graph_diameter(cfg.graph) < cfg.eps_p


def test_local_disagreement_is_the_largest_neighbour_offset():
    """``e_i = max_j |R_i^T (z_j - z_i)|`` over graph neighbours: against the hidden poses, and
    on hand-set offsets (the largest, not their sum; an empty slot does not count)."""
    env, ob, _, p, _ = world_state("nonholonomic", 3, graph="line")
    W = env.unwrapped.config.graph.weights
    L = env.unwrapped.obs_layout
    d = np.linalg.norm(p[None] - p[:, None], axis=-1)
    e = np.where(W > 0, d, 0.0).max(axis=1)
    np.testing.assert_allclose(local_disagreement(L, ob.astype(float)), e, rtol=1e-5)
    ob = ob.astype(float)
    off, mask = L.get(ob, "neighbours", "offset"), L.get(ob, "neighbours", "mask")
    assert mask[0, :, 0].tolist() == [1.0, 0.0] and mask[1, :, 0].tolist() == [1.0, 1.0]
    off[1] = [[0.3, 0.4, 0.0], [0.0, 0.0, -0.2]]  # |.| = 0.5, 0.2
    off[0] = [[0.0, -0.1, 0.0], [9.0, 9.0, 9.0]]  # the second slot is empty (mask 0)
    e = local_disagreement(L, ob)
    assert e[1] == pytest.approx(0.5, rel=1e-15) and e[0] == pytest.approx(0.1, rel=1e-15)


def test_oracle_switch_enters_step_2_just_below_half_eps_p():
    """``switch = None``: step 2 once the global e_p is below eps_p / 2 (not at it)."""
    env = rigid_body_sync_v0.parallel_env("nonholonomic")
    obs, _ = env.reset(seed=0)
    ob = np.stack([obs[a] for a in env.possible_agents]).astype(float)
    pol = baselines.make("nonholonomic", env)
    half = 0.5 * env.unwrapped.config.eps_p
    u = consensus_term(env.unwrapped.obs_layout, ob)
    for e_p, two in ((np.nextafter(half, 0.0), True), (half, False),
                     (half * (1 + 1e-9), False), (0.55 * 2 * half, False)):
        infos = {a: {"position_error": e_p} for a in env.possible_agents}
        assert pol.step2_mask(ob, infos, u).tolist() == [two] * 5, (e_p, half)
        v = pol.twists(ob, infos)[:, :3]
        assert (np.abs(v).max() == 0.0) == two


def _switch_obs(env, body, offsets, weights=None):
    """A reset observation (n, D) whose ``body`` sees its neighbour slots at ``offsets``."""
    obs, _ = env.reset(seed=0)
    ob = np.stack([obs[a] for a in env.possible_agents]).astype(float)
    L = env.unwrapped.obs_layout
    L.get(ob, "neighbours", "offset")[body] = offsets
    if weights is not None:
        L.get(ob, "neighbours", "weight")[body, :, 0] = weights
    return ob


def test_local_switch_enters_just_below_the_default_switch_on():
    """``switch_on = 0.6 eps_p / diam(G)`` by default; with dwell 1 a body whose neighbours are
    within switch_off enters step 2 when m_i (its distance to their weighted mean) is just below
    it, and not just above."""
    env = rigid_body_sync_v0.parallel_env("nonholonomic")
    cfg = env.unwrapped.config
    pol = baselines.make("nonholonomic_local", env, dwell=1)
    on = 0.6 * cfg.eps_p / graph_diameter(cfg.graph)
    assert pol.switch.on == pytest.approx(on, rel=1e-15)
    assert pol.switch.off == pytest.approx(0.9 * cfg.eps_p / graph_diameter(cfg.graph), rel=1e-15)
    L = env.unwrapped.obs_layout
    for x, two in ((on * (1 - 1e-9), True), (on * (1 + 1e-9), False)):
        ob = _switch_obs(env, 0, [[x, 0.0, 0.0], [x, 0.0, 0.0]])  # m_0 = e_0 = x
        pol.reset()
        assert bool(pol.step2_mask(ob, None, consensus_term(L, ob))[0]) == two, (x, on)


def test_local_switch_enters_on_the_dwell_th_consecutive_qualifying_call():
    """Entry after the condition held for ``dwell`` consecutive calls: exactly on the dwell-th,
    and a call that breaks it starts the count again."""
    env = rigid_body_sync_v0.parallel_env("nonholonomic")
    pol = baselines.make("nonholonomic_local", env, dwell=3)
    L = env.unwrapped.obs_layout
    x = 0.5 * pol.switch.on
    yes = _switch_obs(env, 0, [[x, 0.0, 0.0], [x, 0.0, 0.0]])  # m_0 = e_0 < switch_on
    no = _switch_obs(env, 0, [[x, 0.0, 0.0], [1.01 * pol.switch.off, 0.0, 0.0]])  # e_0 > off
    got = [bool(pol.step2_mask(ob, None, consensus_term(L, ob))[0])
           for ob in (yes, yes, no, yes, yes, yes, yes)]
    assert got == [False, False, False, False, False, True, True]


def test_local_switch_measures_the_distance_to_the_weighted_neighbour_mean():
    """``m_i = |a_i| / sum_j w_ij``: with weights 1 and 3 and offsets 0.084 and 0.052 - delta
    along x, the weighted mean lies at 0.06 - 3 delta / 4 (the plain mean near 0.068, the
    unnormalised |a_i| near 0.24); switch_on = 0.06 on this 3-body complete graph, so body 0
    enters for delta > 0 and not for delta < 0."""
    W = np.array([[0.0, 1.0, 3.0], [1.0, 0.0, 2.0], [3.0, 2.0, 0.0]])
    env = rigid_body_sync_v0.parallel_env("nonholonomic", n_agents=3, graph=W)
    cfg = env.unwrapped.config
    pol = baselines.make("nonholonomic_local", env, dwell=1)
    assert pol.switch.on == pytest.approx(0.6 * cfg.eps_p, rel=1e-15)  # diam = 1
    assert pol.switch.on == pytest.approx(0.06, rel=1e-12)
    L = env.unwrapped.obs_layout
    for delta, two in ((1e-7, True), (-1e-7, False)):
        ob = _switch_obs(env, 0, [[0.084, 0.0, 0.0], [0.052 - delta, 0.0, 0.0]])
        assert L.get(ob, "neighbours", "weight")[0, :, 0].tolist() == [1.0, 3.0]
        assert local_disagreement(L, ob)[0] <= pol.switch.off  # only m_0 decides
        pol.reset()
        assert bool(pol.step2_mask(ob, None, consensus_term(L, ob))[0]) == two, delta


def test_oracle_switch_needs_infos():
    env = rigid_body_sync_v0.parallel_env("nonholonomic")
    pol = baselines.make("nonholonomic", env)
    obs, infos = env.reset(seed=0)
    with pytest.raises(ValueError, match="position_error"):
        pol.act(obs, None)


# ------------------------------------------------------------------ SPEC 5.3
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_unicycle_rendezvous(seed):
    r = rollout("unicycle", "unicycle", seed)
    assert r["violation"] == 0.0
    assert r["position_error"][0] > 1.0
    assert r["position_error"][-1] < r["config"].eps_p
    assert r["synchronized"][-1]


# ------------------------------------------------------------------ SPEC 5.4, 5.5
# Seeds 0, 1 and the first seed (of 0-299) whose V_c rises in some step at the preset dt.
AVOIDANCE_SEEDS = {"formation_obstacles": (0, 1, 29), "crowd": (0, 1, 32)}


@pytest.mark.parametrize("scenario", sorted(AVOIDANCE_SEEDS))
def test_avoidance_never_collides_and_Vc_increases_only_by_discretisation(scenario):
    """SPEC 5.4, v_c = 0: V_c is non-increasing in continuous time. At the preset dt a one-step
    rise occurs in a few starts (over seeds 0-299: 23 in formation_obstacles, 7 in crowd; at most
    0.24 % of V_c(0)); at dt / 2 none of those 600 episodes rises beyond rounding. So: small at
    dt, gone at dt / 2. Horizon 20 s: the worst time to sync over those seeds is 12 s."""
    cfg = rigid_body_sync_v0.parallel_env(scenario).unwrapped.config
    assert np.all(cfg.v_c == 0)
    for seed in AVOIDANCE_SEEDS[scenario]:
        for refine in (1, 2):
            # u_cap far above any U reached, so infos' potential is the uncapped V_c (SPEC 6)
            r = rollout("avoidance", scenario, seed, u_cap=1e12, dt=cfg.dt / refine,
                        max_steps=round(20.0 * refine / cfg.dt))
            assert r["collisions"][-1] == 0
            V = r["potential"]
            assert np.all(np.isfinite(V))
            tol = 1e-2 if refine == 1 else 1e-9
            assert np.diff(V).max() <= tol * V[0], (seed, refine, np.diff(V).max(), V[0])
            assert r["synchronized"][-1]


@pytest.mark.parametrize("scenario", sorted(AVOIDANCE_SEEDS))
def test_avoidance_never_collides_on_fresh_seeds(scenario):
    """No collision in any seed (issue 3): seeds no other test or document uses, preset config,
    whole preset horizon; docs/BASELINES.md has the 50-seed run."""
    for seed in range(1000, 1008):
        r = rollout("avoidance", scenario, seed)
        assert r["collisions"][-1] == 0, seed
        assert len(r["collisions"]) == r["config"].max_steps + 1, seed  # ran to the horizon


@pytest.mark.parametrize("scenario", ["formation_obstacles", "crowd"])
def test_nonholonomic_avoidance_never_collides_and_respects_constraints(scenario):
    for seed, m in ((0, 1), (1, 1), (2, 2)):
        # c_att = 0: the potential is V_c's position part, which SPEC 5.5 says does not increase
        r = rollout("nonholonomic_avoidance", scenario, seed, constraints=m, u_cap=1e12,
                    c_att=0.0)
        assert r["collisions"][-1] == 0
        assert r["violation"] == 0.0  # q^T v == 0 exactly
        V = r["potential"]
        # the exact ZOH arc of a turning body adds a small first-order error (measured <= 1e-3)
        assert np.diff(V).max() <= 1e-2 * V[0], (seed, np.diff(V).max(), V[0])
        assert r["position_error"][-1] < r["config"].eps_p


def test_avoidance_deadlocks_where_attraction_and_repulsion_balance():
    """SPEC 5.4's known failure: two bodies whose formation goal lies across an obstacle, on
    its axis of symmetry, stop at its surface: safe, stationary, never synchronized."""
    options = {"positions": [[-3.0, 0.0, 0.0], [3.0, 0.0, 0.0]], "rotations": np.eye(3)[None]
               .repeat(2, axis=0)}
    r = rollout("avoidance", "formation_obstacles", 0, options=options, n_agents=2,
                graph="complete", offsets=[[0.5, 0.0, 0.0], [-0.5, 0.0, 0.0]],
                obstacles=[(0.0, 0.0, 0.0, 0.5)], max_steps=400, u_cap=1e12)
    assert r["collisions"][-1] == 0
    assert r["max_speed"][-1] < 1e-6
    assert r["position_error"][-1] > 1.0
    assert not r["synchronized"][-1]
    assert np.diff(r["potential"]).max() <= 1e-9 * r["potential"][0]


@pytest.mark.parametrize("seed", range(8))
def test_gap_swap_deadlocks_exactly_the_wrong_order_starts(seed):
    """The ``gap_swap`` preset: avoidance synchronizes when body 0 starts left of body 1 (its
    formation place, d_0 = (+0.4, 0, 0) puts p_0 at the left) and otherwise stops head-on,
    (nearly) stationary, safe, at the balance distance 0.551 (envs/scenarios.py)."""
    env = rigid_body_sync_v0.parallel_env("gap_swap")
    obs, infos = env.reset(seed=seed)
    p0, _ = env.unwrapped.poses()
    right_order = p0[0, 0] < p0[1, 0]
    pol = baselines.make("avoidance", env)
    while env.agents:
        obs, _, term, _, infos = env.step(pol.act(obs, infos))
    p, _ = env.unwrapped.poses()
    assert infos["body_0"]["collisions"] == 0
    assert infos["body_0"]["synchronized"] == right_order
    if not right_order:
        assert np.linalg.norm(p[0] - p[1]) == pytest.approx(0.551, abs=2e-3)
        # nearly stationary: the spheres' curvature lets a few of these creep (2 of 23 pass
        # within 4x the horizon)
        assert np.abs(env.unwrapped.twists).max() < 2e-2


# ------------------------------------------------------------------ every policy
MATCHING = {
    "passivity": dict(scenario="sync"),
    "nonholonomic": dict(scenario="nonholonomic", constraints=[0, 1, 2, 1, 2]),
    "nonholonomic_local": dict(scenario="nonholonomic", constraints=2),
    "unicycle": dict(scenario="unicycle"),
    "avoidance": dict(scenario="formation_obstacles"),
    "nonholonomic_avoidance": dict(scenario="crowd", constraints=1),
}


def test_registry_names_every_spec_controller():
    assert set(baselines.POLICIES) == set(MATCHING)
    with pytest.raises(KeyError, match="unknown policy"):
        baselines.make("pasivity", rigid_body_sync_v0.parallel_env("sync"))
    with pytest.raises(KeyError, match="unknown gains"):
        baselines.make("passivity", rigid_body_sync_v0.parallel_env("sync"), kp=1.0)


@pytest.mark.parametrize("name", sorted(MATCHING))
def test_actions_lie_in_the_action_space_for_any_observation(name):
    """Observations drawn from the observation space (unbounded entries Gaussian, also scaled
    up by 1e3): every action is a finite point of the agent's Box."""
    env = rigid_body_sync_v0.parallel_env(**MATCHING[name])
    env.observation_space("body_0").seed(0)
    pol = baselines.make(name, env)
    rng = np.random.default_rng(0)
    for scale in (1.0, 1e3):
        for _ in range(20):
            obs = {a: env.observation_space(a).sample() * np.float32(scale)
                   for a in env.possible_agents}
            infos = {a: {"position_error": float(rng.uniform(0, 0.2))} for a in obs}
            acts = pol.act(obs, infos)
            for a, act in acts.items():
                assert env.action_space(a).contains(act), (name, a, act)


@pytest.mark.parametrize("name", sorted(MATCHING))
def test_policy_reads_only_the_observation(name):
    """A policy bound to another env instance (other hidden poses) acts identically on the same
    observations: nothing but the observation (and design constants) enters."""
    kw = MATCHING[name]
    env_a = rigid_body_sync_v0.parallel_env(**kw)
    env_b = rigid_body_sync_v0.parallel_env(**kw)
    obs, infos = env_a.reset(seed=3)
    env_b.reset(seed=4)
    pa, pb = baselines.make(name, env_a), baselines.make(name, env_b)
    for _ in range(3):
        acts_a, acts_b = pa.act(obs, infos), pb.act(obs, infos)
        for a in acts_a:
            np.testing.assert_array_equal(acts_a[a], acts_b[a])
        obs, _, _, _, infos = env_a.step(acts_a)
        env_b.step(acts_b)


@pytest.mark.parametrize("name", sorted(MATCHING))
def test_batched_observations_match_single_env_calls(name):
    """``act_array`` on (E, n, D) equals E separate calls: leading batch dims are independent."""
    kw = MATCHING[name]
    env = rigid_body_sync_v0.parallel_env(**kw)
    stack, errs = [], []
    for seed in range(3):
        obs, infos = env.reset(seed=seed)
        stack.append(np.stack([obs[a] for a in env.possible_agents]))
        errs.append(infos["body_0"]["position_error"])
    batch = np.stack(stack)
    pol = baselines.make(name, env)
    together = pol.act_array(batch, {"position_error": np.array(errs)})
    for e in range(3):
        pol.reset()
        alone = pol.act_array(batch[e], {"position_error": errs[e]})
        np.testing.assert_allclose(together[e], alone, rtol=0, atol=1e-15)


@pytest.mark.parametrize("name, overrides", [
    ("passivity", dict(graph="ring")),
    ("nonholonomic", dict(constraints=[0, 1, 2] * 33 + [1])),
    ("nonholonomic_local", dict(constraints=2)),
    ("unicycle", dict(planar=True, constraints=2)),
    ("avoidance", dict()),
    ("nonholonomic_avoidance", dict(constraints=1)),
])
def test_act_for_100_bodies(name, overrides):
    env = rigid_body_sync_v0.parallel_env("crowd", n_agents=100, **overrides)
    pol = baselines.make(name, env)
    obs, infos = env.reset(seed=0)
    for _ in range(2):
        acts = pol.act(obs, infos)
        assert len(acts) == 100
        assert all(env.action_space(a).contains(x) for a, x in acts.items())
        obs, _, _, _, infos = env.step(acts)
        if not env.agents:  # passivity has no avoidance: a dense start may collide at once
            break


# ------------------------------------------------------------------ refusals (SPEC 3, 5)
@pytest.mark.parametrize("name, kw, words", [
    ("passivity", dict(scenario="nonholonomic"), ["SPEC 5.1", "m_i = 0"]),
    ("passivity", dict(scenario="unicycle"), ["SPEC 5.1", "m_i = 0"]),
    ("avoidance", dict(scenario="nonholonomic"), ["SPEC 5.4", "m_i = 0"]),
    ("avoidance", dict(scenario="sync"), ["SPEC 5.4", "symmetric", "SA2/SA3"]),
    ("nonholonomic", dict(scenario="sync"), ["SPEC 5.2", "symmetric", "SA2/SA3"]),
    ("nonholonomic_local", dict(scenario="sync"), ["SPEC 5.2", "symmetric", "SA2/SA3"]),
    ("nonholonomic_avoidance", dict(scenario="sync", constraints=1),
     ["SPEC 5.5", "symmetric", "SA2/SA3"]),
    ("unicycle", dict(scenario="nonholonomic"), ["SPEC 5.3", "planar"]),
    ("nonholonomic", dict(scenario="nonholonomic", v_c=(0.1, 0.0, 0.0)), ["SPEC 5.2", "v_c"]),
    ("nonholonomic_local", dict(scenario="nonholonomic", w_c=(0.0, 0.0, 0.1)), ["SPEC 5.2", "w_c"]),
    # its step 2 stands still, which would drop the reference motion (constraints 0 or not)
    ("nonholonomic_avoidance", dict(scenario="formation_obstacles", v_c=(0.1, 0.0, 0.0)),
     ["SPEC 5.5", "v_c", "step 2"]),
    ("nonholonomic_avoidance", dict(scenario="formation_obstacles", constraints=1,
                                    w_c=(0.0, 0.0, 0.1)), ["SPEC 5.5", "w_c"]),
    # one line at any n: the first non-holonomic body named, not every m_i
    ("passivity", dict(scenario="sync", n_agents=3000, graph="ring", constraints=[0] * 2999 + [1]),
     ["SPEC 5.1", "for 1 of 3000 bodies (first body_2999, m = 1)"]),
])
def test_policies_refuse_envs_that_break_their_assumptions(name, kw, words):
    env = rigid_body_sync_v0.parallel_env(**kw)
    with pytest.raises(ValueError) as err:
        baselines.make(name, env)
    for w in words:
        assert w in str(err.value), (w, str(err.value))
    assert len(str(err.value)) < 400


# ------------------------------------------------------------------ gains
def _every_gain():
    for name, cls in sorted(baselines.POLICIES.items()):
        for gain, default in sorted(cls.default_gains().items()):
            yield name, gain, default


@pytest.mark.parametrize("name, gain, default", list(_every_gain()))
def test_bad_gains_are_refused_at_construction_naming_policy_gain_and_range(name, gain,
                                                                            default):
    from baselines.base import ANY_GAIN, MAX_GAIN, GainError

    rule = baselines.POLICIES[name].gain_ranges.get(gain, ANY_GAIN)
    env = rigid_body_sync_v0.parallel_env(**MATCHING[name])
    bad = [float("nan"), float("inf"), -float("inf"), 1e400, 10**400, -1, -1e-12, "abc", "1",
           True, np.True_, 1j, [1.0], np.array([1.0, 2.0]), MAX_GAIN * 1.01, rule.low - 1e-9]
    bad += [None] if default is not None else []
    bad += [rule.low] if rule.open_low else []  # k: SPEC 5.4, K = k I positive definite
    bad += [2.5] if rule.integer else []
    for value in bad:
        with pytest.raises(GainError) as err:
            baselines.make(name, env, **{gain: value})
        text = str(err.value)
        assert text.startswith(f"{name}: gain {gain} must be ") and "got " in text, text
        assert f"{'>' if rule.open_low else '>='} {rule.low:g} and <= {MAX_GAIN:g}" in text, text
    # the edges of the range and numpy scalars are taken, and act() stays finite (a gain of
    # 1e154 overflowed a saturation's |u|)
    good = [np.float32(0.5) if rule.open_low else rule.low, 3, np.int64(2), MAX_GAIN]
    for value in good:
        pol = baselines.make(name, env, **{gain: value})
        obs, infos = env.reset(seed=0)
        for _ in range(3):
            acts = pol.act(obs, infos)
            for a in acts.values():
                assert np.isfinite(a).all(), (value, a)
            obs, *_, infos = env.step(acts)
    if default is None:
        assert baselines.make(name, env, **{gain: None}).gains[gain] is None


def test_safety_filter_gains_keep_its_bounds():
    from baselines.base import GainError
    from baselines.safety import SafetyFilter

    env = rigid_body_sync_v0.parallel_env("crowd")
    for gains, words in [({"rate": 0}, "rate must be a finite real number > 0 and <= 1"),
                         ({"rate": 1.0001}, "<= 1"), ({"rate": float("nan")}, "rate"),
                         ({"margin": 0.0}, "margin must be a finite real number > 0"),
                         ({"rounds": 1.5}, "rounds must be an integer >= 0"),
                         ({"rounds": -1}, "rounds must be an integer >= 0")]:
        with pytest.raises(GainError, match=words):
            SafetyFilter(env, **gains)
    assert SafetyFilter(env, rate=1, rounds=0).gains["rate"] == 1


def test_graph_diameter_above_the_exact_bound_is_an_upper_bound_within_twice(monkeypatch):
    """Above EXACT_DIAMETER_BODIES, graph_diameter is an upper bound of the exact diameter, at
    most twice it, exact on lines and square grids of odd sides; checked against the exact
    search by lowering the bound, on named and random connected graphs."""
    import scipy.sparse as sp

    import baselines.nonholonomic as nh
    from envs.core.graph import Graph

    rng = np.random.default_rng(5)
    graphs = [(name, Graph.named(name, n)) for name in ("grid", "ring", "line", "star")
              for n in (17, 64, 81, 101)]
    for _ in range(6):  # a random tree plus random chords: connected, symmetric
        n = int(rng.integers(20, 200))
        rows = np.arange(1, n)
        cols = np.array([rng.integers(0, i) for i in rows])
        extra = rng.integers(0, n, (2, int(rng.integers(0, n))))
        keep = extra[0] != extra[1]
        i = np.concatenate([rows, extra[0][keep]])
        j = np.concatenate([cols, extra[1][keep]])
        w = sp.coo_matrix((np.ones(i.size), (i, j)), shape=(n, n)).tocsr()
        graphs.append(("random", Graph(((w + w.T) > 0).astype(float).toarray())))
    for name, g in graphs:
        exact = graph_diameter(g)
        monkeypatch.setattr(nh, "EXACT_DIAMETER_BODIES", 8)
        bound = graph_diameter(g)
        monkeypatch.undo()
        assert exact <= bound <= 2 * exact, (name, g, exact, bound)
        if g.n % 2 and (name == "line" or (name == "grid" and g.n == 81)):  # odd sides
            assert bound == exact, (name, g, exact, bound)
    # a 5,000-body ring builds its local switch from the bound (the dense view stops at 4,096)
    env = rigid_body_sync_v0.parallel_env("nonholonomic", n_agents=5000, graph="ring")
    assert baselines.make("nonholonomic_local", env).switch.off > 0


def test_graph_diameter_counts_hops_both_ways_on_a_graph_that_passes_as_symmetric(monkeypatch):
    """Graph.is_symmetric tolerates 1e-12, so a one-way arc of 1e-13 may sit in an undirected
    graph: the diameter counts hops both ways there, as LocalSwitch's bound does (every edge a
    body sees is within switch_off). A 40-body line with an arc from its first body to its last
    is then a ring (diameter 20); directed hops had given 39 exact and 28 as the bound."""
    import baselines.nonholonomic as nh
    from envs.core.graph import Graph

    n = 40
    w = Graph.named("line", n).weights.copy()
    w[0, n - 1] = 1e-13  # one way only
    g = Graph(w)
    assert g.is_symmetric
    exact = graph_diameter(g)
    assert exact == n // 2
    monkeypatch.setattr(nh, "EXACT_DIAMETER_BODIES", 8)
    assert exact <= graph_diameter(g) <= 2 * exact


@pytest.mark.parametrize("env", [None, "sync", 3])
def test_a_policy_given_no_env_says_what_env_it_needs(env):
    with pytest.raises(TypeError, match=r"Passivity: env must be a rigid_body_sync_v0 env.*got "):
        baselines.make("passivity", env)
