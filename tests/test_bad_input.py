"""Bad input gets a clear exception and changes nothing (issue 2, "Bad input"); collisions stay
finite (SPEC 6).

Every rejected call is made on one of two envs that share a seed and a history; afterwards the two
must agree on poses, step count and twists, take the same next step, and draw the same next start
from their rng (``assert_unchanged``).
"""
from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from envs import make_config, rigid_body_sync_v0
from envs.core.graph import Graph
from envs.core.potentials import potential_shares
from envs.core.so3 import exp_so3

ENVS = {
    "uniform": dict(scenario="sync", max_steps=50),                      # one action size
    "mixed": dict(scenario="nonholonomic", constraints=[0, 1, 2, 1, 0], max_steps=50),
    "planar": dict(scenario="unicycle", max_steps=50),
}


def good_actions(env, rng):
    return {a: rng.uniform(-1, 1, env.action_space(a).shape).astype(np.float32)
            for a in env.agents}


def make(kind="uniform", seed=3, steps=2, **extra):
    env = rigid_body_sync_v0.parallel_env(**dict(ENVS[kind], **extra)) if kind in ENVS \
        else rigid_body_sync_v0.parallel_env(kind, **extra)
    env.reset(seed=seed)
    rng = np.random.default_rng(0)
    for _ in range(steps):
        env.step(good_actions(env, rng))
    return env


def assert_same_step(out1, out2):
    obs1, rew1, term1, trunc1, info1 = out1
    obs2, rew2, term2, trunc2, info2 = out2
    assert obs1.keys() == obs2.keys()
    for a in obs1:
        assert np.array_equal(obs1[a], obs2[a])
    assert (rew1, term1, trunc1, info1) == (rew2, term2, trunc2, info2)


def assert_unchanged(env, twin):
    """``env`` (which saw bad input) is indistinguishable from ``twin`` (which did not)."""
    p, R = env.poses()
    p2, R2 = twin.poses()
    assert np.array_equal(p, p2) and np.array_equal(R, R2)
    assert env.num_steps == twin.num_steps
    assert env.agents == twin.agents
    assert np.array_equal(env.twists, twin.twists)
    if env.agents:
        acts = good_actions(env, np.random.default_rng(1))
        assert_same_step(env.step(acts), twin.step(acts))
    # the rng: the next unseeded reset draws the same start
    o1, i1 = env.reset()
    o2, i2 = twin.reset()
    for a in o1:
        assert np.array_equal(o1[a], o2[a])
    assert i1 == i2


def check_rejected(env, twin, call, exc, words):
    with pytest.raises(exc) as err:
        call(env)
    msg = str(err.value)
    for w in words:
        assert w in msg, f"{w!r} not in {msg!r}"
    assert_unchanged(env, twin)


# ---------------------------------------------------------------------------- actions
def _with(agent, value):
    """Good actions for everyone, ``value(size)`` for ``agent`` (index into possible_agents)."""
    def build(env):
        acts = good_actions(env, np.random.default_rng(2))
        a = env.possible_agents[agent]
        acts[a] = value(env.action_space(a).shape[0])
        return acts, a, f"({env.action_space(a).shape[0]},)"
    return build


ACTION_CASES = {
    "nan": (_with(1, lambda k: np.r_[np.zeros(k - 1), np.nan]), ValueError, ["finite"]),
    "inf": (_with(2, lambda k: np.full(k, np.inf)), ValueError, ["finite"]),
    "-inf": (_with(0, lambda k: np.r_[-np.inf, np.zeros(k - 1)]), ValueError, ["finite"]),
    "too_short": (_with(2, lambda k: np.zeros(k - 1)), ValueError, ["shape", "SIZE"]),
    "too_long": (_with(1, lambda k: np.zeros(k + 1)), ValueError, ["shape", "SIZE"]),
    "2d": (_with(3, lambda k: np.zeros((1, k))), ValueError, ["shape", "SIZE"]),
    "scalar": (_with(0, lambda k: 0.5), ValueError, ["shape", "SIZE"]),
    "empty": (_with(1, lambda k: []), ValueError, ["shape", "SIZE"]),
    "string": (_with(1, lambda k: "fast"), ValueError, ["real numbers", "SIZE"]),
    "numeric_strings": (_with(2, lambda k: ["0.5"] * k), ValueError, ["real numbers", "SIZE"]),
    "none": (_with(3, lambda k: None), ValueError, ["real numbers", "SIZE"]),
    "dict": (_with(0, lambda k: {"v": 1.0}), ValueError, ["real numbers", "SIZE"]),
    "complex": (_with(1, lambda k: np.full(k, 0.5 + 1j)), ValueError, ["real numbers", "SIZE"]),
    "none_inside": (_with(0, lambda k: [0.1] * (k - 1) + [None]), ValueError, ["real numbers"]),
    "ragged": (_with(1, lambda k: [0.1, [0.2]] + [0.0] * (k - 2)), ValueError, ["real numbers"]),
    # finite in a long double, infinite once cast to float64 (where long double is float64,
    # as on Windows, this is float64's inf: refused as "finite" all the same)
    "beyond_float64": (_with(2, lambda k: np.full(k, np.longdouble(10) ** 400)), ValueError,
                       ["finite"]),
    # numpy calls its __array__, which raises what it likes (torch: RuntimeError for a tensor
    # that requires grad)
    "unconvertible": (_with(2, lambda k: _Unconvertible()), ValueError, ["real numbers", "SIZE"]),
}


class _Unconvertible:
    def __array__(self, dtype=None, copy=None):
        raise RuntimeError("Can't call numpy() on Tensor that requires grad")


@pytest.mark.parametrize("kind", list(ENVS))
@pytest.mark.parametrize("case", list(ACTION_CASES))
def test_bad_action_is_a_valueerror_naming_the_agent_and_expected_shape(kind, case):
    build, exc, words = ACTION_CASES[case]
    env, twin = make(kind), make(kind)
    acts, agent, size = build(env)
    words = [agent] + [size if w == "SIZE" else w for w in words]
    check_rejected(env, twin, lambda e: e.step(acts), exc, words)


AEC_BAD = {"nan": lambda k: np.r_[np.zeros(k - 1), np.nan], "too_short": lambda k: np.zeros(k - 1),
           "string": lambda k: "fast", "none": lambda k: None}


@pytest.mark.parametrize("case", list(AEC_BAD))
def test_aec_refuses_a_bad_action_at_its_own_turn_and_stays_usable(case):
    """The AEC env checks an action when its agent steps, not when the last agent does; the
    refused action is not kept, and the cycle then steps as a twin's that saw no bad input."""
    _, exc, words = ACTION_CASES[case]
    env, twin = (rigid_body_sync_v0.env(**ENVS["mixed"]) for _ in range(2))
    env.reset(seed=4)
    twin.reset(seed=4)
    acts = {a: np.full(env.action_space(a).shape, 0.2, np.float32) for a in env.possible_agents}
    for e in (env, twin):
        e.step(acts[e.agent_selection])  # body_0's turn
    bad_agent = env.agent_selection
    assert bad_agent == "body_1"
    size = env.action_space(bad_agent).shape[0]
    with pytest.raises(exc) as info:
        env.step(AEC_BAD[case](size))
    for w in [bad_agent] + [f"({size},)" if w == "SIZE" else w for w in words]:
        assert w in str(info.value)
    assert env.agent_selection == bad_agent  # still its turn
    for _ in range(2 * len(env.possible_agents)):
        agent = env.agent_selection
        assert twin.agent_selection == agent
        env.step(acts[agent])
        twin.step(acts[agent])
        assert np.array_equal(env.observe(agent), twin.observe(agent))
        assert env.rewards == twin.rewards


def test_aec_steps_each_agents_action_as_given_at_its_turn_not_a_reused_buffer():
    """One array reused for every agent's turn (a common AEC loop), or changed after its turn
    (to NaN, after the check), still steps what each agent gave: the buffer keeps copies."""
    env = rigid_body_sync_v0.env("sync")
    par = rigid_body_sync_v0.parallel_env("sync")
    env.reset(seed=0)
    par.reset(seed=0)
    buf = np.zeros(6, np.float32)
    first = np.full(6, 0.1, np.float32)  # body_0's own array, spoiled after its turn
    given = {}
    for k, agent in enumerate(env.possible_agents):
        act = first if k == 0 else buf
        act[:] = 0.1 * (k + 1)
        given[agent] = act.copy()
        env.step(act)
        if k == 0:
            first[0] = np.nan  # after body_0's check, before the last turn steps the cycle
    obs = par.step(given)[0]
    assert np.array_equal(env.unwrapped.twists, par.unwrapped.twists)
    for agent in env.possible_agents:
        assert np.array_equal(env.observe(agent), obs[agent])


@pytest.mark.parametrize("actions", [
    [np.zeros(6)] * 4, np.zeros((4, 6)), None, (np.zeros(6),) * 4, "body_0",
], ids=["list", "array", "none", "tuple", "str"])
def test_actions_that_are_not_a_dict_are_rejected(actions):
    env, twin = make(), make()
    check_rejected(env, twin, lambda e: e.step(actions), ValueError,
                   ["actions must be a dict", type(actions).__name__])


@pytest.mark.parametrize("kind", list(ENVS))
@pytest.mark.parametrize("bad_key", ["body_99", "body_-1", "agent_0", 0, None])
def test_unknown_agent_is_a_keyerror_naming_it_and_the_agents(kind, bad_key):
    env, twin = make(kind), make(kind)
    acts = good_actions(env, np.random.default_rng(2))
    acts[bad_key] = np.zeros(2)
    check_rejected(env, twin, lambda e: e.step(acts), KeyError,
                   [repr(bad_key), "body_0", env.possible_agents[-1]])


@pytest.mark.parametrize("kind", list(ENVS))
def test_missing_agent_is_a_keyerror_naming_it(kind):
    env, twin = make(kind), make(kind)
    acts = good_actions(env, np.random.default_rng(2))
    del acts["body_1"]
    check_rejected(env, twin, lambda e: e.step(acts), KeyError, ["no action for ['body_1']"])
    check_rejected(env, twin, lambda e: e.step({}), KeyError, ["no action for", "body_0"])


def test_missing_agent_is_named_even_after_env_agents_was_changed_by_hand():
    env, twin = make(), make()
    for e in (env, twin):  # `agents` is a public list; the step must not trust it
        e.agents.remove("body_3")
    acts = {a: np.zeros(env.action_space(a).shape) for a in env.agents}
    with pytest.raises(KeyError, match=r"no action for \['body_3'\]"):
        env.step(acts)
    for e in (env, twin):
        e.agents.append("body_3")
    assert_unchanged(env, twin)


def test_step_after_the_episode_ended_says_call_reset():
    env, twin = make(steps=0, max_steps=3), make(steps=0, max_steps=3)
    rng1, rng2 = np.random.default_rng(5), np.random.default_rng(5)
    for _ in range(3):
        *_, trunc, _ = env.step(good_actions(env, rng1))
        twin.step(good_actions(twin, rng2))
    assert all(trunc.values()) and env.agents == []
    acts = {a: np.zeros(6) for a in env.possible_agents}
    check_rejected(env, twin, lambda e: e.step(acts), ValueError, ["episode has ended",
                                                                   "call reset()"])
    assert env.num_steps == 0 and env.agents == env.possible_agents  # reset by assert_unchanged


def test_step_before_reset_says_call_reset():
    env = rigid_body_sync_v0.parallel_env("sync")
    with pytest.raises(ValueError, match=r"call reset\(\) before the first step"):
        env.step({a: np.zeros(6) for a in env.possible_agents})
    assert env.agents == []
    env.reset(seed=0)  # and the env still works
    env.step({a: np.zeros(6) for a in env.possible_agents})
    assert env.num_steps == 1


def test_state_poses_twists_and_render_before_reset_say_call_reset():
    """Before the first reset there are no poses: the global state, the poses, the twists and a
    frame are refused, not zeros or a drawing of placeholder poses."""
    env = rigid_body_sync_v0.parallel_env("sync", render_mode="rgb_array")
    for read in (env.state, env.poses, lambda: env.twists, env.render):
        with pytest.raises(ValueError, match=r"call reset\(\) first"):
            read()
    env.reset(seed=0)
    p, R = env.poses()
    assert np.array_equal(env.state(), np.concatenate([p.ravel(), R.ravel()]).astype(np.float32))
    assert np.array_equal(env.twists, np.zeros((env.config.n, 6)))
    pytest.importorskip("matplotlib")
    assert env.render().ndim == 3


def test_vec_env_frames_before_reset_say_call_reset():
    """The vector envs draw no frame of placeholder poses either."""
    from training.gym_vec import make_gym_vec_env
    from training.vec_env import make_vec_env

    for venv, read in ((make_vec_env("sync", num_envs=2, render_mode="rgb_array"), "get_images"),
                       (make_gym_vec_env("sync", num_envs=2, render_mode="rgb_array"), "render")):
        with pytest.raises(ValueError, match=rf"{read}: call reset\(\) first"):
            getattr(venv, read)()


# ---------------------------------------------------------------------------- configs
DISCONNECTED = np.kron(np.eye(2), np.ones((2, 2))) - np.eye(4)  # bodies {0, 1} and {2, 3}


@pytest.mark.parametrize("kwargs, exc, words", [
    (dict(graph=DISCONNECTED), ValueError, ["'graph'", "strongly connected"]),
    (dict(graph=Graph.named("line", 4).weights * np.tri(4)), ValueError,  # one-way line
     ["'graph'", "strongly connected"]),
    (dict(collision_radius=0.6, avoidance_radius=0.6), ValueError,
     ["'avoidance_radius'", "R > collision_radius"]),
    (dict(collision_radius=0.5, avoidance_radius=0.3), ValueError, ["'avoidance_radius'", "R >"]),
    (dict(dt=0.0), ValueError, ["'dt'", "> 0"]),
    (dict(dt=-0.05), ValueError, ["'dt'", "> 0"]),
    (dict(dt=1e-310), ValueError, ["'dt'", ">= 1e-09"]),  # 1 / dt (render_fps) overflowed
    (dict(scenario="crowd", n_agents=2000, n_nearby=1025), ValueError,
     ["'n_nearby'", "at most 1024 slots", "1025"]),
    (dict(graph="seed_example", graph_weight=5e8), ValueError,  # valid alone, not as w * 5
     ["'graph_weight'", "'seed_example'", "<= 1e+09"]),
    (dict(constraints=3), ValueError, ["'constraints'", "0, 1 or 2"]),
    (dict(constraints=-1), ValueError, ["'constraints'", "0, 1 or 2"]),
    (dict(constraints=[0, 1, 2, 5]), ValueError, ["'constraints'", "0, 1 or 2"]),
    (dict(scenario="rendezvous"), KeyError, ["'rendezvous'", "sync", "crowd"]),
    (dict(max_step=3), KeyError, ["'max_step'", "did you mean 'max_steps'"]),
    (dict(colisions=False), KeyError, ["'colisions'", "did you mean 'collisions'"]),
    (dict(render_mod="rgb_array"), KeyError,  # not reward_mode: the constructor's own argument
     ["'render_mod'", "did you mean the argument 'render_mode'"]),
    (dict(treads=2), KeyError, ["'treads'", "did you mean the argument 'threads'"]),
    (dict(seed=3), KeyError, ["'seed'", "reset(seed=...)"]),
    (dict(max_steps=3, max_cycles=3), ValueError, ["max_steps", "max_cycles"]),
    (dict(scenario="formation_obstacles", n_agents=40, init_radius=0.5, formation_spacing=0.6,
          obstacles=[]), ValueError, ["init_radius = 0.5", "never more than collision_radius",
                                      "every draw is valid above 1.77"]),
    (dict(scenario="formation_obstacles", obstacles=[(0.0, 0.0, 0.0, 8.0)], init_radius=5.0),
     ValueError, ["inside obstacle 0", "wherever a body starts", "init_radius"]),
    (dict(max_cycles=0), ValueError, ["'max_steps'", ">= 1", "given as 'max_cycles'"]),
    (dict(scenario=["sync"]), TypeError, ["scenario must be a name", "'crowd'", "['sync']"]),
    (dict(render_mode="rgb"), ValueError, ["render_mode", "rgb_array"]),
])
@pytest.mark.parametrize("entry", ["parallel_env", "env"])
def test_invalid_config_is_rejected_naming_the_field(kwargs, exc, words, entry):
    with pytest.raises(exc) as err:
        getattr(rigid_body_sync_v0, entry)(**kwargs)
    for w in words:
        assert w in str(err.value), f"{w!r} not in {err.value}"


# ---------------------------------------------------------------------------- initial poses
def _start(kind, seed=11):
    """A valid start for ``kind``'s config, drawn by a separate env."""
    return make(kind, seed=seed, steps=0).poses()


def _overlap(p, R, cfg):
    p[4] = p[1] + (0.5 * cfg.collision_radius, 0.0, 0.0)
    return {"positions": p, "rotations": R}, ["body_1 and body_4 overlap", "collision_radius"]


def _touching(p, R, cfg):  # exactly r apart counts as a collision (SPEC 4: |p_i - p_j| <= r)
    p[0] = (0.0, 0.0, 40.0)  # far from everything, and |p_0 - p_3| == r exactly in floats
    p[3] = (0.0, cfg.collision_radius, 40.0)
    assert np.linalg.norm(p[0] - p[3]) == cfg.collision_radius
    return {"positions": p, "rotations": R}, ["body_0 and body_3 overlap"]


def _in_obstacle(p, R, cfg):
    p[2] = cfg.obstacle_centres[1]
    return {"positions": p, "rotations": R}, ["body_2 is inside obstacle 1", "collision_radius"]


def _near_obstacle(p, R, cfg):  # within r of the surface
    c, rho = cfg.obstacle_centres[0], cfg.obstacle_radii[0]
    p[5] = c + (rho + 0.5 * cfg.collision_radius) * np.array([0.0, 0.0, 1.0])
    return {"positions": p, "rotations": R}, ["body_5 is inside obstacle 0"]


def _scaled_rotation(p, R, cfg):
    R[3] = 1.01 * R[3]
    return {"positions": p, "rotations": R}, ["'rotations' of body_3", "not a rotation"]


def _reflection(p, R, cfg):
    R[2] = R[2] @ np.diag([1.0, 1.0, -1.0])  # orthogonal, det -1
    return {"positions": p, "rotations": R}, ["body_2", "not a rotation"]


def _sheared(p, R, cfg):
    R[0] = R[0] + 1e-3 * np.triu(np.ones((3, 3)), 1)
    return {"positions": p, "rotations": R}, ["body_0", "not a rotation"]


def _huge_rotation(p, R, cfg):  # finite: its defect overflows to inf, without a warning
    R[3] = R[3] * 1e200
    return {"positions": p, "rotations": R}, ["'rotations' of body_3 is not a rotation matrix"]


def _overflowing_rotation(p, R, cfg):  # finite, but its det is NaN: no comparison refuses it
    R[3] = [[9.04e307, -1.64e308, 1.69e308], [-8.29e307, -1.67e308, -1.06e308],
            [-1.48e308, 1.15e308, 1.38e308]]
    return {"positions": p, "rotations": R}, ["'rotations' of body_3 is not a rotation matrix"]


def _nan_rotation(p, R, cfg):
    R[5, 1, 1] = np.nan
    return {"positions": p, "rotations": R}, ["'rotations' of body_5 must be finite"]


def _inf_position(p, R, cfg):
    p[4, 2] = np.inf
    return {"positions": p, "rotations": R}, ["'positions' of body_4 must be finite"]


def _short_positions(p, R, cfg):
    return {"positions": p[:-1], "rotations": R}, ["'positions'", "(6, 3)", "(5, 3)"]


def _flat_positions(p, R, cfg):
    return {"positions": p[:, :2]}, ["'positions'", "(6, 3)"]


def _flat_rotations(p, R, cfg):
    return {"positions": p, "rotations": R.reshape(6, 9)}, ["'rotations'", "(6, 3, 3)"]


def _string_positions(p, R, cfg):
    return {"positions": "origin"}, ["'positions'", "real array", "(6, 3)"]


def _ragged_rotations(p, R, cfg):
    return {"rotations": [np.eye(3)] * 5 + [np.eye(2)]}, ["'rotations'", "real array"]


def _complex_positions(p, R, cfg):
    return {"positions": p + 1j}, ["'positions'", "real array"]


def _overlap_positions_only(p, R, cfg):  # the sim samples the rotations: must not eat the rng
    p[4] = p[1]
    return {"positions": p}, ["body_1 and body_4 overlap"]


def _bad_rotations_only(p, R, cfg):
    R[1] = -R[1]
    return {"rotations": R}, ["body_1", "not a rotation"]


POSE_CASES = {f.__name__[1:]: f for f in (
    _overlap, _touching, _in_obstacle, _near_obstacle, _scaled_rotation, _reflection, _sheared,
    _huge_rotation, _overflowing_rotation, _nan_rotation, _inf_position, _short_positions, _flat_positions, _flat_rotations,
    _string_positions, _ragged_rotations, _complex_positions, _overlap_positions_only,
    _bad_rotations_only)}


@pytest.mark.parametrize("case", list(POSE_CASES))
def test_bad_initial_poses_are_rejected_naming_the_body(case):
    import warnings

    env, twin = make("formation_obstacles"), make("formation_obstacles")
    p, R = _start("formation_obstacles")
    options, words = POSE_CASES[case](p.copy(), R.copy(), env.config)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # the error, and no numpy warning beside
        check_rejected(env, twin, lambda e: e.reset(options=options), ValueError,
                       ["reset options"] + words)
    # the same call with a seed is rejected too, and also leaves the env alone
    check_rejected(env, twin, lambda e: e.reset(seed=1, options=options), ValueError, words)


@pytest.mark.parametrize("kind", ["uniform", "planar"])
def test_a_near_rotation_start_is_projected_onto_so3_and_an_exact_one_kept(kind):
    """A rotation accepted within ROTATION_TOL (1e-6) starts as its nearest rotation, so the
    attitude entries of observations and state stay in their [-1, 1] bounds; a rotation exact to
    float64 rounding keeps its bits."""
    from envs.core.initial import ROTATION_TOL
    from envs.core.so3 import rotation_defect

    env = make(kind, steps=0)
    p, R = env.poses()
    near = R.copy()
    near[:, 0, 0] *= 1 + 4.5e-7  # an entry at 1 would read 1.00000045 (> 1 in float32 too)
    near[:, 1, 0] *= 1 - 3e-7
    assert 1e-7 < rotation_defect(near).max() <= ROTATION_TOL
    obs, _ = env.reset(options={"positions": p, "rotations": near})
    got = env.poses()[1]
    assert rotation_defect(got).max() < 1e-14 and np.abs(got - near).max() < ROTATION_TOL
    for _ in range(20):
        assert all(env.observation_space(a).contains(obs[a]) for a in obs)
        assert env.state_space.contains(env.state())
        obs, *_ = env.step({a: np.full(env.action_space(a).shape, 0.9) for a in env.agents})
    env.reset(options={"positions": p, "rotations": R})
    assert np.array_equal(env.poses()[1], R)


def test_the_unchanged_check_detects_a_consumed_rng():
    """Guard for ``assert_unchanged``: an extra unseeded reset on one twin must be caught."""
    env, twin = make(), make()
    env.reset()
    with pytest.raises(AssertionError):
        assert_unchanged(env, twin)


@pytest.mark.parametrize("mutate, words", [
    (lambda p, R: p.__setitem__((0, 2), 0.1), ["body_0 is not planar"]),
    (lambda p, R: R.__setitem__(3, exp_so3(np.array([0.3, 0.0, 0.0]))), ["body_3 is not planar"]),
])
def test_non_planar_start_in_the_planar_variant_is_rejected(mutate, words):
    env, twin = make("planar"), make("planar")
    p, R = _start("planar")
    mutate(p, R)
    check_rejected(env, twin, lambda e: e.reset(options={"positions": p, "rotations": R}),
                   ValueError, words)


def test_a_planar_start_within_tolerance_starts_exactly_in_the_plane():
    """Planar: a given start within PLANAR_TOL of the plane (z, tilt) starts with z = 0 and a
    rotation exactly about z, and stays there; an exact one keeps its bits; one just beyond the
    tolerance is refused, naming the body and by how much it is off."""
    from envs.core.initial import PLANAR_TOL
    from envs.core.so3 import rotation_defect

    env = make("planar", steps=0)
    p, R = _start("planar")
    near_p, near_R = p.copy(), R.copy()
    near_p[1, 2] = 1e-12
    near_R[2, 2, 0] = near_R[2, 0, 2] = 2e-10  # a tilt of 2e-10 rad
    env.reset(options={"positions": near_p, "rotations": near_R})
    for _ in range(30):
        q, Q = env.poses()
        assert (q[:, 2] == 0).all() and (Q[:, 2, :2] == 0).all() and (Q[:, :2, 2] == 0).all()
        assert (Q[:, 2, 2] == 1).all() and rotation_defect(Q).max() < 1e-13
        env.step({a: np.full(env.action_space(a).shape, 0.7) for a in env.agents})
    env.reset(options={"positions": p, "rotations": R})
    assert np.array_equal(env.poses()[0], p) and np.array_equal(env.poses()[1], R)
    off = p.copy()
    off[2, 2] = 2 * PLANAR_TOL
    twin = make("planar", steps=0)
    twin.reset(options={"positions": p, "rotations": R})
    check_rejected(env, twin, lambda e: e.reset(options={"positions": off, "rotations": R}),
                   ValueError, ["body_2 is not planar", "within 1e-09", "off by 2e-09"])


def test_a_rotation_just_beyond_the_tolerance_says_by_how_much():
    """The defect is shown with the digits that put it above ROTATION_TOL: at 3, a matrix
    2.5e-13 beyond it read "1e-06 > 1e-06"."""
    env, twin = make("uniform"), make("uniform")
    p, R = env.poses()
    bad = R.copy()
    bad[1] = np.eye(3)
    bad[1, 0, 0] += 5e-7
    check_rejected(env, twin, lambda e: e.reset(options={"positions": p, "rotations": bad}),
                   ValueError, ["body_1 is not a rotation matrix", "= 1.0000003e-06 > 1e-06"])


@pytest.mark.parametrize("options", [[1, 2], "positions", 5])
def test_options_that_are_not_a_dict_are_rejected(options):
    env, twin = make(), make()
    check_rejected(env, twin, lambda e: e.reset(options=options), ValueError,
                   ["options must be a dict", "positions", "rotations"])


def test_unknown_option_warns_naming_it():
    """pettingzoo.test passes ``{"options": 1}``, so unrelated unknown keys warn, not raise."""
    env, twin = make(), make()
    with pytest.warns(UserWarning, match=r"ignoring unknown options \['options'\]"):
        env.reset(seed=4, options={"options": 1})
    twin.reset(seed=4)
    assert_unchanged(env, twin)


@pytest.mark.parametrize("typo,meant", [("positons", "positions"), ("Positions", "positions"),
                                        ("rotation", "rotations"), ("rotatoins", "rotations")])
def test_misspelt_pose_option_is_a_keyerror_with_a_suggestion(typo, meant):
    env, twin = make(), make()
    env.reset(seed=2)
    twin.reset(seed=2)
    check_rejected(env, twin, lambda e: e.reset(options={typo: np.zeros((4, 3))}), KeyError,
                   [typo, f"did you mean {meant!r}"])


# ---------------------------------------------------------------------------- clipping
@pytest.mark.parametrize("kind", list(ENVS))
@pytest.mark.parametrize("gain", [1.5, 40.0, 1e300])
def test_out_of_range_finite_actions_are_clipped_to_the_unit_box(kind, gain):
    big, clipped = make(kind, steps=0), make(kind, steps=0)
    rng = np.random.default_rng(9)
    for _ in range(10):
        acts = {a: gain * rng.uniform(-1, 1, big.action_space(a).shape) for a in big.agents}
        assert any(np.abs(x).max() > 1 for x in acts.values())
        out = big.step(acts)
        ref = clipped.step({a: np.clip(x, -1.0, 1.0) for a, x in acts.items()})
        assert_same_step(out, ref)
        assert np.array_equal(big.twists, clipped.twists)
    am = big.action_model
    lin = np.linalg.norm(big.twists[:, :3], axis=1)
    assert np.all(lin <= am.v_max * np.sqrt(3 - am.m) * (1 + 1e-12))
    assert np.all(np.abs(big.twists[:, 3:]) <= am.w_max)


# ---------------------------------------------------------------------------- collisions
def _expected_rewards(cfg, V, V_prev, hit, effort):
    """The reward documented in envs/core/batch.py (SPEC 6)."""
    s, dt = cfg.reward_scale, cfg.dt
    if cfg.reward_mode == "global":
        tot = np.sum(s * V * dt + cfg.effort_weight * effort + cfg.collision_penalty * hit)
        return np.full(len(V), -tot / len(V))
    if cfg.reward_mode == "potential":
        x = -s * V * dt
    elif cfg.reward_mode == "progress":
        x = s * (V_prev - V)
    else:
        x = s * (np.log(V_prev + cfg.log_progress_c) - np.log(V + cfg.log_progress_c))
    return x - cfg.effort_weight * effort - cfg.collision_penalty * hit


def _crash(mode, start, actions, **extra):
    """One step from ``start`` with ``actions``; returns everything the test inspects."""
    env = rigid_body_sync_v0.parallel_env(
        "sync", n_agents=2, graph="complete", constraints=0, offsets="circle",
        formation_spacing=1.0, collisions=True, v_max=1.0, reward_mode=mode, effort_weight=0.1,
        reward_scale=2.0, collision_penalty=50.0, **extra)
    _, info0 = env.reset(seed=0, options={"positions": start, "rotations": np.tile(np.eye(3),
                                                                                    (2, 1, 1))})
    assert not any(v["min_clearance"] <= 0 for v in info0.values())
    out = env.step({a: np.asarray(x, float) for a, x in zip(env.possible_agents, actions)})
    return env, info0, out


CRASHES = {
    # two bodies meet head-on exactly at the origin: d = 0, U infinite before the cap
    "coincident": (np.array([[-0.5, 0, 0], [0.5, 0, 0]]), [[1, 0, 0, 0, 0, 0], [-1, 0, 0, 0, 0, 0]],
                   dict(dt=0.5), [True, True]),
    # they stop just inside the collision radius
    "inside_r": (np.array([[-0.5, 0, 0], [0.5, 0, 0]]), [[1, 0, 0, 0, 0, 0], [-1, 0, 0, 0, 0, 0]],
                 dict(dt=0.41), [True, True]),
    # body 0 is driven onto an obstacle's centre (|p - o| = 0: mu = rho / 0); body 1 is far away
    "obstacle_centre": (np.array([[0.0, 0, 0], [-3.0, 0, 0]]), [[1, 0, 0, 0, 0, 0], [0] * 6],
                        dict(dt=1.0, obstacles=[(1.0, 0.0, 0.0, 0.3)]), [True, False]),
}


@pytest.mark.parametrize("mode", ["potential", "progress", "global", "log_progress"])
@pytest.mark.parametrize("crash", list(CRASHES))
def test_collision_is_finite_penalised_and_terminates_everyone(mode, crash):
    start, actions, extra, hit = CRASHES[crash]
    env, info0, (obs, rew, term, trunc, info) = _crash(mode, start, actions, **extra)
    cfg = env.config
    p, R = env.poses()
    if crash == "coincident":
        assert np.array_equal(p[0], p[1])
    # finite everywhere
    for a in env.possible_agents:
        assert np.isfinite(obs[a]).all() and env.observation_space(a).contains(obs[a])
        assert math.isfinite(rew[a])
        assert all(math.isfinite(float(v)) for v in info[a].values())
    assert np.isfinite(env.state()).all()
    # every body terminated, none truncated, the episode is over
    assert all(term.values()) and not any(trunc.values()) and env.agents == []
    hit = np.array(hit)
    assert [info[a]["min_clearance"] <= 0 for a in env.possible_agents] == hit.tolist()
    assert info["body_0"]["collisions"] == hit.sum()
    # V_i with capped U (SPEC 6), and the documented reward with the penalty applied
    V = potential_shares(p, R, cfg.offsets, cfg.graph.weights, r=cfg.collision_radius,
                         R_avoid=cfg.avoidance_radius, centres=cfg.obstacle_centres,
                         radii=cfg.obstacle_radii, c_att=cfg.c_att, collisions=cfg.collisions,
                         u_cap=cfg.u_cap)
    assert np.isfinite(V).all()
    shares = np.array([info[a]["potential_share"] for a in env.possible_agents])
    np.testing.assert_allclose(shares, V, rtol=1e-12)
    V_prev = np.array([info0[a]["potential_share"] for a in env.possible_agents])
    tw = env.twists
    effort = (tw ** 2).sum(axis=1) * cfg.dt
    expected = _expected_rewards(cfg, V, V_prev, hit, effort)
    np.testing.assert_allclose([rew[a] for a in env.possible_agents], expected, rtol=1e-12)
    if mode != "global":  # the penalty lands on the colliding bodies only
        no_penalty = _expected_rewards(cfg, V, V_prev, np.zeros(2, bool), effort)
        np.testing.assert_allclose(expected, no_penalty - cfg.collision_penalty * hit)
    # the next step is refused until reset
    with pytest.raises(ValueError, match="call reset"):
        env.step({a: np.zeros(6) for a in env.possible_agents})


def test_rewards_stay_finite_when_bodies_pile_up():
    """Random full-speed actions in the dense crowd collide quickly; everything stays finite."""
    env = rigid_body_sync_v0.parallel_env("crowd", max_steps=40)
    rng = np.random.default_rng(0)
    ended_by_collision = 0
    for episode in range(5):
        env.reset(seed=episode)
        while env.agents:
            acts = {a: np.sign(rng.uniform(-1, 1, env.action_space(a).shape)) for a in env.agents}
            obs, rew, term, _, info = env.step(acts)
            assert all(np.isfinite(o).all() for o in obs.values())
            assert all(math.isfinite(r) for r in rew.values())
            assert all(math.isfinite(i["potential"]) for i in info.values())
        ended_by_collision += all(term.values())
    assert ended_by_collision > 0  # the test did reach collisions


def test_no_warnings_from_a_clean_episode():
    """Bad input is an exception, not a warning: a valid episode emits none."""
    env = rigid_body_sync_v0.parallel_env("formation_obstacles", max_steps=20)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env.reset(seed=0)
        rng = np.random.default_rng(0)
        while env.agents:
            env.step(good_actions(env, rng))


def test_reset_positions_beyond_the_world_limit_are_rejected():
    env, twin = make(), make()
    p, R = env.unwrapped.poses()
    p[3] = (1e160, 0.0, 0.0)
    check_rejected(env, twin, lambda e: e.reset(options={"positions": p}), ValueError,
                   ["body_3", "positions", "1e+09"])


# ---------------------------------------------------------------------------- seeds
@pytest.mark.parametrize("seed", [-1, -(2**70), True, False, np.True_, 1.5, 2.0, "3", [1],
                                  np.float64(2.0)], ids=repr)
def test_bad_seed_is_a_valueerror_naming_it(seed):
    env, twin = make(), make()
    check_rejected(env, twin, lambda e: e.reset(seed=seed), ValueError,
                   ["reset: seed must be None or an integer >= 0", f"got {seed!r}"])


def test_a_numpy_integer_seed_is_that_seed():
    env, twin = make(steps=0), make(steps=0)
    o1, _ = env.reset(seed=np.int64(5))
    o2, _ = twin.reset(seed=5)
    assert all(np.array_equal(o1[a], o2[a]) for a in o1)


# ---------------------------------------------------------------------------- policies
def _policy_env(name):
    """An env of the first scenario that policy ``name`` accepts."""
    import baselines
    from envs import SCENARIOS

    for sc in SCENARIOS:
        env = rigid_body_sync_v0.parallel_env(sc, max_steps=20)
        try:
            return env, baselines.make(name, env)
        except ValueError:
            continue
    raise AssertionError(f"no scenario fits {name}")


def _policy_names():
    import baselines

    return list(baselines.POLICIES)


def _obs_with(agent, value):
    def build(obs):
        bad = {a: o.copy() for a, o in obs.items()}
        bad[agent] = value(obs[agent])
        return bad
    return build


OBS_CASES = {
    "nan": (_obs_with("body_1", lambda o: np.r_[o[:-1], np.nan]), ValueError,
            ["observation of body_1 must be finite"]),
    "inf": (_obs_with("body_2", lambda o: np.full_like(o, np.inf)), ValueError,
            ["observation of body_2 must be finite"]),
    "short": (_obs_with("body_0", lambda o: o[:-1]), ValueError,
              ["observation of body_0 must have shape"]),
    "2d": (_obs_with("body_3", lambda o: o[None]), ValueError,
           ["observation of body_3 must have shape"]),
    "string": (_obs_with("body_1", lambda o: "near"), ValueError,
               ["observation of body_1 must be real numbers"]),
    "complex": (_obs_with("body_0", lambda o: o + 1j), ValueError,
                ["observation of body_0 must be real numbers"]),
    "none": (_obs_with("body_2", lambda o: None), ValueError,
             ["observation of body_2 must be real numbers"]),
    "unknown_agent": (lambda obs: dict(obs, body_99=obs["body_0"]), KeyError,
                      ["unknown agent 'body_99'"]),
    "list": (lambda obs: list(obs.values()), ValueError, ["observations must be a dict"]),
    "array": (lambda obs: np.stack(list(obs.values())), ValueError,
              ["observations must be a dict"]),
}


@pytest.mark.parametrize("case", list(OBS_CASES))
@pytest.mark.parametrize("name", _policy_names())
def test_policy_act_rejects_bad_observations_naming_the_body(name, case):
    env, policy = _policy_env(name)
    obs, infos = env.reset(seed=0)
    build, exc, words = OBS_CASES[case]
    with pytest.raises(exc) as err:
        policy.act(build(obs), infos)
    for w in words:
        assert w in str(err.value), f"{w!r} not in {err.value}"
    assert policy.name in str(err.value)
    # and a good call afterwards still acts, with finite actions
    acts = policy.act(obs, infos)
    assert acts.keys() == obs.keys() and all(np.isfinite(a).all() for a in acts.values())


def test_a_batch_too_large_for_this_machine_is_refused_naming_the_fields(monkeypatch):
    """Each of num_envs, n_agents, n_nearby and n_obstacle_slots is bounded, their product is
    not: a batch over half of this machine's memory is refused before anything is allocated
    (a lazily granted allocation is killed when touched, not a MemoryError)."""
    import envs.core.batch as batch
    from envs import make_config
    from envs.core.batch import BatchSim

    cfg = make_config("crowd", n_agents=1000, n_nearby=64)
    D = BatchSim(cfg, 1).layout.size
    one = 1000 * (8 * D + batch._BODY_BYTES)  # an env's estimate
    pages = {"SC_PAGE_SIZE": 4096, "SC_PHYS_PAGES": 4 * one // 4096}  # half: two envs' worth
    monkeypatch.setattr(batch.os, "sysconf", lambda name: pages[name])
    BatchSim(cfg, 1)
    with pytest.raises(ValueError, match=rf"BatchSim: 4 env\(s\) x 1000 bodies \(n_agents\) with "
                                         rf"{D} observation floats each \(graph degree 4, n_nearby"
                                         r" 64, n_obstacle_slots 0\).*lower num_envs, n_agents, "
                                         r"n_nearby or n_obstacle_slots"):
        BatchSim(cfg, 4)
    monkeypatch.undo()  # this machine's memory: four such envs fit
    BatchSim(cfg, 4)


def test_given_rotations_alone_are_checked_before_any_position_is_drawn():
    """A bad rotation is named at once, not after a draw of positions that may take long to fail
    (a crowded ring of 10,000 bodies said only 'could not draw valid initial poses')."""
    from envs import make_config
    from envs.core.batch import BatchSim, seeded_rng

    cfg = make_config("sync", init="ring", init_radius=0.2, n_agents=8, graph="ring",
                      collisions=True, offsets="circle")  # almost no draw fits
    sim = BatchSim(cfg, 1)
    R = np.tile(np.eye(3), (8, 1, 1))
    R[3] = np.diag([1.0, 1.0, -1.0])  # a reflection
    rng = seeded_rng(0)
    before = rng.bit_generator.state
    with pytest.raises(ValueError, match=r"reset options: 'rotations' of body_3 is not a rotation"):
        sim.reset([rng], rotations=R)
    assert rng.bit_generator.state == before


def test_agent_errors_of_a_large_env_name_the_range_not_every_agent():
    """A list of 100,000 names made a 1 MB message: past a few, the agents are named as a
    range and a missing list by its first names and a count."""
    env = rigid_body_sync_v0.parallel_env("crowd", n_agents=300)
    env.reset(seed=0)
    for call, words in ((lambda: env.step({}), ["no action for ['body_0',", "and 292 more",
                                                 "body_0 ... body_299"]),
                        (lambda: env.step({"body_300": np.zeros(6)}),
                         ["'body_300'", "body_0 ... body_299"]),
                        (lambda: env.action_space("x"), ["'x'", "body_0 ... body_299"])):
        with pytest.raises(KeyError) as err:
            call()
        msg = str(err.value)
        assert len(msg) < 300, msg
        for w in words:
            assert w in msg, msg


def test_a_failed_first_unseeded_reset_leaves_the_env_without_a_generator():
    env = rigid_body_sync_v0.parallel_env("crowd", n_agents=4)
    with pytest.raises(ValueError, match="collision"):
        env.reset(options={"positions": np.zeros((4, 3))})  # every body at one point
    assert env.np_random_seed is None and env._np_random is None
    env.reset()
    assert env.np_random_seed is not None


def test_a_0d_integer_array_is_an_integer_field_as_a_0d_float_is_a_real_one():
    cfg = make_config("crowd", n_agents=np.array(5), max_steps=np.array(7), dt=np.array(0.04))
    assert (cfg.n_agents, cfg.max_steps, cfg.dt) == (5, 7, 0.04)
    assert type(cfg.n_agents) is int
    for bad in (np.array(True), np.array(5.0), np.array([5])):
        with pytest.raises(ValueError, match="'n_agents'"):
            make_config("crowd", n_agents=bad)
