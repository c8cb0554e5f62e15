"""The safety filter (baselines/safety.py): no collision from any policy, the per-step gap bound,
and what it leaves alone."""
import numpy as np
import pytest

import baselines
from baselines.base import Policy
from baselines.safety import SafetyFilter
from envs import rigid_body_sync_v0
from envs.core.so3 import random_rotations


class RandomPolicy(Policy):
    """Full-speed random actions (a worst case for the filter), seeded."""

    name = "random"

    def __init__(self, env, seed=0):
        super().__init__(env)
        self.rng = np.random.default_rng(seed)

    def act_array(self, obs, infos=None):
        obs = np.asarray(obs)
        return np.sign(self.rng.uniform(-1, 1, obs.shape[:-1] + (6,)))


class Charge(Policy):
    """Every body heads at full speed for the nearest thing it sees (body or obstacle)."""

    name = "charge"

    def twists(self, obs, infos=None):
        L = self.layout
        parts = []
        for block, field in (("nearby", "position"), ("obstacles", "point")):
            if L.block(block).slots:
                x = L.get(obs, block, field)[..., 0, :]
                parts.append(np.where(L.get(obs, block, "mask")[..., 0, :] > 0, x, 0.0))
        v = sum(parts) if parts else np.zeros(obs.shape[:-1] + (3,))
        v = 10.0 * v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)
        return np.concatenate([v, np.zeros_like(v)], axis=-1)


def pair_gaps(env):
    """Distances minus r of every body pair (when collisions count) and body-obstacle pair."""
    cfg = env.unwrapped.config
    p, _ = env.unwrapped.poses()
    out = []
    if cfg.collisions:
        d = np.linalg.norm(p[:, None] - p[None], axis=-1)
        out.append(d[np.triu_indices(len(p), 1)])
    if len(cfg.obstacles):
        c, rho = cfg.obstacle_centres, cfg.obstacle_radii
        out.append((np.linalg.norm(p[:, None] - c[None], axis=-1) - rho).ravel())
    return np.concatenate(out) - cfg.collision_radius


CASES = {
    "crowd-random": ("crowd", dict(max_steps=150), RandomPolicy),
    "crowd-charge": ("crowd", dict(max_steps=150), Charge),
    "obstacles-charge": ("formation_obstacles", dict(max_steps=200, v_max=2.0), Charge),
    "obstacles-m2-random": ("formation_obstacles", dict(max_steps=150, constraints=2),
                            RandomPolicy),
    "crowd-few-slots": ("crowd", dict(max_steps=150, n_nearby=2), Charge),
    "passivity-crowd": ("crowd", dict(max_steps=300), "passivity"),
}


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("seed", [0, 1234])
def test_filtered_policies_never_collide_and_gaps_shrink_by_at_most_the_rate(case, seed):
    scenario, overrides, inner = CASES[case]
    env = rigid_body_sync_v0.parallel_env(scenario, **overrides)
    pol = inner if isinstance(inner, str) else None
    base = baselines.make(pol, env) if pol else inner(env)
    f = SafetyFilter(env, base)
    beta, r_s = f.gains["rate"], f.r_s - env.unwrapped.config.collision_radius
    obs, infos = env.reset(seed=seed)
    f.reset()
    gaps = pair_gaps(env)
    while env.agents:
        obs, _, term, _, infos = env.step(f.act(obs, infos))
        new = pair_gaps(env)
        assert not any(term.values()), "a filtered policy collided"
        # SPEC 2 + the barrier: every gap above r_s shrinks at most by the factor 1 - rate;
        # a gap below r_s (only at the start) never shrinks. Rounding: float32 observations.
        above = gaps > r_s
        bound = np.where(above, r_s + (1 - beta) * (gaps - r_s), gaps)
        # pairs seen by neither body (beyond the sensing radius) are far: no bound needed
        far = gaps > env.unwrapped.config.sensing_radius - env.unwrapped.config.collision_radius
        assert np.all((new >= bound - 1e-5) | far)
        gaps = new
    assert infos["body_0"]["collisions"] == 0


def test_the_filter_leaves_free_bodies_and_angular_velocity_alone():
    env = rigid_body_sync_v0.parallel_env("formation_obstacles")
    obs, _ = env.reset(seed=3)
    O = np.stack([obs[a] for a in env.possible_agents]).astype(float)
    f = SafetyFilter(env)
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (len(O), 6))
    out = f.filter_actions(O, acts)
    np.testing.assert_array_equal(out[:, 3:], acts[:, 3:])  # angular part untouched
    L = env.unwrapped.obs_layout
    free = (L.get(O, "nearby", "mask")[..., 0].sum(-1) == 0) & \
        (L.get(O, "obstacles", "mask")[..., 0].sum(-1) == 0)
    assert free.any()
    np.testing.assert_allclose(out[free], acts[free], rtol=0, atol=1e-15)


def test_constraint_rows_are_the_displacement_of_the_exact_step():
    """``a . v`` (the filter's row) equals ``u . (body-frame displacement over the step)`` of
    the env's exact SE(3) step (SPEC 2), for any held twist."""
    env = rigid_body_sync_v0.parallel_env("formation_obstacles", dt=0.15)
    obs, _ = env.reset(seed=5)
    f = SafetyFilter(env)
    rng = np.random.default_rng(1)
    p0, R0 = env.unwrapped.poses()
    acts = rng.uniform(-1, 1, (env.unwrapped.config.n_agents, 6))
    tw = env.unwrapped.action_model.decode(acts)
    env.step({a: acts[i] for i, a in enumerate(env.possible_agents)})
    p1, _ = env.unwrapped.poses()
    disp = np.einsum("nji,nj->ni", R0, p1 - p0)  # body-frame displacement
    from baselines.safety import displacement_row
    from envs.core.so3 import exp_coefficients

    for i in range(len(acts)):
        u = tw[i, 3:] * f.dt
        _, b, c = exp_coefficients(float(np.linalg.norm(u)))
        for axis in np.eye(3):
            a = np.array(displacement_row(*axis, *u, b, c, f.dt))
            assert a @ tw[i, :3] == pytest.approx(axis @ disp[i], abs=1e-12)


def test_nonholonomic_bodies_stay_nonholonomic_under_the_filter():
    env = rigid_body_sync_v0.parallel_env("formation_obstacles", constraints=2, max_steps=100)
    f = SafetyFilter(env, RandomPolicy(env, seed=2))
    obs, infos = env.reset(seed=4)
    am = env.unwrapped.action_model
    while env.agents:
        obs, *_, infos = env.step(f.act(obs, infos))
        tw = env.unwrapped.twists
        qv = np.einsum("nkl,nk->nl", am.forbidden, tw[:, :3])
        assert np.abs(qv).max() < 1e-12


def test_bad_gains_and_blind_configs_are_refused():
    env = rigid_body_sync_v0.parallel_env("crowd")
    with pytest.raises(ValueError, match="rate"):
        SafetyFilter(env, rate=1.5)
    with pytest.raises(KeyError, match="unknown gains"):
        SafetyFilter(env, rtae=0.5)
    with pytest.raises(ValueError, match="n_nearby = 0"):
        SafetyFilter(rigid_body_sync_v0.parallel_env("crowd", n_nearby=0))
    with pytest.raises(ValueError, match="sensing_radius"):
        SafetyFilter(rigid_body_sync_v0.parallel_env("crowd", v_max=20.0, dt=0.05))


class HeadOn(Policy):
    """Two bodies driven straight at each other at full speed, for ever."""

    name = "head_on"

    def twists(self, obs, infos=None):
        v = np.zeros(obs.shape[:-1] + (6,))
        v[..., 0, 0], v[..., 1, 0] = 10.0, -10.0
        return v


@pytest.mark.parametrize("rate", [0.5, 1.0])
def test_the_least_margin_keeps_bodies_driven_head_on_apart(rate):
    """A margin below MARGIN_ULPS float32 steps of r is refused, naming it (with 1e-9 two bodies
    driven head-on collided: the float32 observation's rounding exceeds it); at the least margin
    allowed they close on r_s for 300 steps and never touch."""
    from baselines.safety import MARGIN_ULPS

    env = rigid_body_sync_v0.parallel_env("crowd", n_agents=2, graph="ring", max_steps=300)
    floor = MARGIN_ULPS * float(np.finfo(np.float32).eps) * env.unwrapped.config.collision_radius
    with pytest.raises(ValueError, match=r"gain 'margin' must be >= .*float32.*got 1e-09"):
        SafetyFilter(env, HeadOn(env), margin=1e-9)
    f = SafetyFilter(env, HeadOn(env), margin=floor, rate=rate)
    obs, infos = env.reset(options={"positions": [[-0.5, 0, 0], [0.5, 0, 0]],
                                    "rotations": np.tile(np.eye(3), (2, 1, 1))})
    steps = 0
    while env.agents:
        obs, _, term, _, infos = env.step(f.act(obs, infos))
        steps += 1
        assert not any(term.values()), f"collided at step {steps}"
    assert steps == 300
    assert pair_gaps(env).min() < 2 * floor  # they did close on the margin


def test_a_policy_with_only_act_is_wrapped_as_its_policy_is():
    """README: the filter wraps any policy; an object with only ``act(observations, infos)``
    gets the same filtered actions as the ``Policy`` it forwards to. Bad actions from it name
    the body; an object with neither ``act`` nor ``act_array`` is refused when wrapped."""
    env = rigid_body_sync_v0.parallel_env("crowd")

    class Forward:
        def __init__(self, inner, spoil=None):
            self.inner, self.spoil = inner, spoil

        def act(self, observations, infos):
            out = self.inner.act(observations, infos)
            if self.spoil:
                out["body_3"] = self.spoil
            return out

    inner = baselines.make("avoidance", env)
    a, b = SafetyFilter(env, inner), SafetyFilter(env, Forward(inner))
    obs, infos = env.reset(seed=1)
    for _ in range(5):
        x, y = a.act(obs, infos), b.act(obs, infos)
        assert x.keys() == y.keys() and all(np.array_equal(x[k], y[k]) for k in x)
        obs, _, _, _, infos = env.step(x)
    for spoil in ([np.nan] * 6, [0.0] * 2, "fast"):
        with pytest.raises(ValueError, match="action of body_3 must be finite real numbers"):
            SafetyFilter(env, Forward(inner, spoil)).act(obs, infos)
    with pytest.raises(TypeError, match="needs act"):
        SafetyFilter(env, object())


def test_a_policy_subclass_with_only_act_is_wrapped_through_its_act():
    """``Policy.implements_act``: overriding ``act`` alone is enough, so the filter wraps such a
    subclass through its ``act`` (its inherited ``act_array`` ends in the unimplemented
    ``twists``) and gets what wrapping a plain object with that ``act`` gets; a subclass that
    overrides none of the act methods is refused when wrapped."""
    env = rigid_body_sync_v0.parallel_env("crowd")
    inner = baselines.make("avoidance", env)

    class ActOnly(baselines.Policy):
        name = "act_only"

        def act(self, observations, infos=None):
            return inner.act(observations, infos)

    class Plain:
        def act(self, observations, infos=None):
            return inner.act(observations, infos)

    assert ActOnly.implements_act()
    a, b = SafetyFilter(env, ActOnly(env)), SafetyFilter(env, Plain())
    obs, infos = env.reset(seed=2)
    for _ in range(5):
        x, y = a.act(obs, infos), b.act(obs, infos)
        assert x.keys() == y.keys() and all(np.array_equal(x[k], y[k]) for k in x)
        obs, _, _, _, infos = env.step(x)

    class Nothing(baselines.Policy):
        name = "nothing"

    with pytest.raises(TypeError, match="needs act"):
        SafetyFilter(env, Nothing(env))


def _stacked(env, obs):
    return np.stack([obs[a] for a in env.possible_agents]).astype(float)


def test_a_pair_already_inside_the_margin_is_not_pushed_and_does_not_close():
    """Module doc: every constraint is ``a . v <= b`` with ``b = share beta max(d - r_s, 0)
    >= 0``, so ``v = 0`` always satisfies them and a gap already below ``r_s = r + margin`` never
    shrinks. Two bodies started at ``d = r + margin / 2``: a zero linear velocity stays exactly
    zero (whatever the angular velocity), a receding one is kept, and driven head-on (turning)
    for 20 steps their distance never shrinks."""
    env = rigid_body_sync_v0.parallel_env("crowd", n_agents=2, graph="ring")
    cfg = env.unwrapped.config
    f = SafetyFilter(env)
    d = cfg.collision_radius + 0.5 * f.gains["margin"]
    obs, _ = env.reset(options={"positions": [[0.0, 0, 0], [d, 0, 0]],
                                "rotations": np.tile(np.eye(3), (2, 1, 1))})
    O = _stacked(env, obs)
    gap = np.linalg.norm(env.unwrapped.obs_layout.get(O, "nearby", "position")[:, 0], axis=-1)
    assert np.all((gap > cfg.collision_radius) & (gap < f.r_s))
    rng = np.random.default_rng(3)
    for _ in range(5):
        acts = np.zeros((2, 6))
        acts[:, 3:] = rng.uniform(-1, 1, (2, 3))
        still = f.filter_actions(O, acts)
        np.testing.assert_array_equal(still[:, :3], 0.0)
        np.testing.assert_array_equal(still[:, 3:], acts[:, 3:])
    away = np.zeros((2, 6))
    away[:, 0] = [-1.0, 1.0]
    np.testing.assert_array_equal(f.filter_actions(O, away), away)
    dist = pair_gaps(env)[0]
    for _ in range(20):
        acts = np.zeros((2, 6))
        acts[:, 0] = [1.0, -1.0]  # full speed along body x (head-on at first), turning
        acts[:, 3:] = rng.uniform(-1, 1, (2, 3))
        obs, _, term, _, _ = env.step(dict(zip(env.possible_agents,
                                               f.filter_actions(_stacked(env, obs), acts))))
        assert not any(term.values())
        new = pair_gaps(env)[0]
        assert new >= dist - 1e-7
        dist = new


def test_a_body_with_every_nearby_slot_full_moves_at_most_the_farthest_gaps_share():
    """Module doc: with n_nearby < n - 1 and every ``nearby`` slot full, a body cannot see past
    its farthest slot, so the filter also limits ``|v| dt`` to that slot's share
    ``(beta / 2) (d_far - r_s)``; a body with a free slot is not limited so."""
    env = rigid_body_sync_v0.parallel_env("crowd", n_agents=4, graph="ring", n_nearby=2)
    f = SafetyFilter(env)
    # body 0 sees bodies 1 and 2 (its 2 slots, full); body 3 is beyond sensing_radius
    obs, _ = env.reset(options={"positions": [[0.0, 0, 0], [0.5, 0, 0], [0, 0.7, 0],
                                              [0, 0, -3.0]],
                                "rotations": np.tile(np.eye(3), (4, 1, 1))})
    O = _stacked(env, obs)
    L = env.unwrapped.obs_layout
    assert L.get(O, "nearby", "mask")[0, :, 0].tolist() == [1.0, 1.0]
    assert L.get(O, "nearby", "mask")[3, :, 0].tolist() == [0.0, 0.0]
    d_far = np.linalg.norm(L.get(O, "nearby", "position")[0], axis=-1).max()
    share = 0.5 * f.gains["rate"] * (d_far - f.r_s)
    v = np.zeros((4, 3))
    v[:, 2] = 3.0  # along z: no observed body is in the way (every row's a . v = 0)
    out = f.safe_velocity(O, v, np.zeros((4, 3)))
    speed = np.linalg.norm(out, axis=-1)
    assert speed[0] * f.dt <= share * (1 + 1e-12)
    assert speed[0] * f.dt == pytest.approx(share, rel=1e-12)  # limited to exactly that
    np.testing.assert_allclose(out[0] / speed[0], [0.0, 0.0, 1.0], atol=1e-15)  # direction kept
    np.testing.assert_array_equal(out[3], v[3])  # a free slot: nothing unseen, no cap


def test_a_body_heading_at_an_obstacle_closes_beta_of_its_gap():
    """Module doc: ``u_ik . J(w dt) v dt <= beta max(d_ik - r_s, 0)`` for an observed obstacle
    surface (the whole gap's beta, not a pair's half). A body sent at full speed straight at an
    obstacle, turning as it goes, moves along the approach direction by exactly that (the exact
    step of the env, SPEC 2)."""
    env = rigid_body_sync_v0.parallel_env("formation_obstacles")
    cfg = env.unwrapped.config
    o, rho = cfg.obstacle_centres[0], cfg.obstacle_radii[0]
    p = np.array([[6.0 * np.cos(a), 6.0 * np.sin(a), 0.0] for a in np.arange(6) * np.pi / 3])
    approach = np.array([0.0, -0.6, -0.8])  # world direction from body 0 to the obstacle
    p[0] = o - (rho + 0.28) * approach
    R = random_rotations(np.random.default_rng(4), 6, np.pi / 4)
    obs, _ = env.reset(options={"positions": p, "rotations": R})
    f = SafetyFilter(env)
    O = _stacked(env, obs)
    L = env.unwrapped.obs_layout
    assert L.get(O, "nearby", "mask")[0].sum() == 0  # only the obstacle constrains body 0
    assert L.get(O, "obstacles", "mask")[0, :, 0].tolist() == [1.0, 0.0, 0.0]
    point = L.get(O, "obstacles", "point")[0, 0]
    d = np.linalg.norm(point)
    acts = np.zeros((6, 6))
    acts[0, :3] = point / d  # full speed (v_max dt = 0.05 > beta (d - r_s) = 0.035) at it
    acts[0, 3:] = [0.3, -0.2, 0.5]
    out = f.filter_actions(O, acts)
    env.step({a: out[i] for i, a in enumerate(env.possible_agents)})
    p1, _ = env.unwrapped.poses()
    closed = (p1[0] - p[0]) @ approach
    assert cfg.v_max * cfg.dt > f.gains["rate"] * (d - f.r_s) + 0.01  # the filter had to act
    assert closed == pytest.approx(f.gains["rate"] * (d - f.r_s), abs=1e-6)
