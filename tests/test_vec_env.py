"""The SB3 vector env over the batched core (training/vec_env.py), against SB3's expectations."""
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from envs import rigid_body_sync_v0  # noqa: E402
from envs.core.batch import BatchSim, seeded_rng  # noqa: E402
from training import make_vec_env  # noqa: E402


def parallel_rollout(scenario, seed, actions, **overrides):
    """Observations (T + 1, n, D), rewards (T, n) of the ParallelEnv under ``actions`` (T, n, k)."""
    env = rigid_body_sync_v0.parallel_env(scenario, **overrides)
    obs, _ = env.reset(seed=seed)
    agents = env.possible_agents
    out, rew = [np.stack([obs[a] for a in agents])], []
    for a in actions:
        obs, r, *_ = env.step(dict(zip(agents, a)))
        out.append(np.stack([obs[x] for x in agents]))
        rew.append([r[x] for x in agents])
    return np.array(out), np.array(rew)


def test_slot_e_n_plus_i_is_body_i_of_env_e_and_env_e_starts_as_seed_plus_e():
    E, seed = 3, 40
    v = make_vec_env("formation_obstacles", E, seed=seed, reward_mode="log_progress")
    n = v.n_agents
    assert v.num_envs == E * n and v.batch_size == E
    obs = v.reset()
    assert obs.shape == (E * n, v.observation_space.shape[0]) and obs.dtype == np.float32
    rng = np.random.default_rng(0)
    T = 6
    acts = rng.uniform(-1, 1, (T, E, n, v.action_size)).astype(np.float32)
    got_obs, got_rew = [obs], []
    for t in range(T):
        o, r, d, _ = v.step(acts[t].reshape(E * n, -1))
        assert not d.any()
        got_obs.append(o)
        got_rew.append(r)
    for e in range(E):
        ref_obs, ref_rew = parallel_rollout("formation_obstacles", seed + e, acts[:, e],
                                            reward_mode="log_progress")
        for t in range(T + 1):
            assert np.array_equal(got_obs[t][e * n:(e + 1) * n], ref_obs[t])
        for t in range(T):
            np.testing.assert_array_equal(got_rew[t][e * n:(e + 1) * n],
                                          ref_rew[t].astype(np.float32))


def test_truncation_auto_resets_with_terminal_observation_and_timelimit_flag():
    E, seed, T = 2, 7, 4
    v = make_vec_env("sync", E, seed=seed, max_steps=T)
    n = v.n_agents
    v.reset()
    zeros = np.zeros((E * n, v.action_size), np.float32)
    ret = np.zeros(E * n)
    for t in range(T):
        obs, rew, dones, infos = v.step(zeros)
        ret += rew
    assert dones.all() and dones.dtype == np.bool_
    ref_obs, ref_rew = parallel_rollout("sync", seed + 1, np.zeros((T, n, v.action_size)),
                                        max_steps=T)
    for i in range(n):
        info = infos[n + i]
        assert info["TimeLimit.truncated"] is True
        assert np.array_equal(info["terminal_observation"], ref_obs[-1][i])
        assert info["episode"]["l"] == T
        assert info["episode"]["r"] == pytest.approx(ref_rew[:, i].sum(), rel=1e-6)
        assert info["is_success"] in (True, False)
    assert "metrics" in infos[0] and "metrics" in infos[n] and "metrics" not in infos[1]
    # the returned observation is the next start: env 1's second draw from its own stream
    sim = BatchSim(v.config, num_envs=1)
    rng = seeded_rng(seed + 1)
    sim.reset(rng)
    sim.reset(rng)
    assert np.array_equal(obs[n:2 * n], sim.obs[0])
    assert not np.array_equal(obs[n:2 * n], ref_obs[0])


@pytest.mark.parametrize("scenario", ["sync", "crowd", "formation_obstacles"])
def test_an_episodes_min_clearance_is_nan_only_where_nothing_can_be_hit(scenario):
    T = 3
    v = make_vec_env(scenario, 1, seed=0, max_steps=T)
    n = v.n_agents
    v.reset()
    clear = []
    for _ in range(T):
        clear.append(v.sim.clearance[0].min())  # before the auto-reset replaces it
        obs, rew, dones, infos = v.step(np.zeros((n, v.action_size), np.float32))
    got = infos[0]["metrics"]["min_clearance"]
    if not v.config.collisions and len(v.config.obstacles) == 0:
        assert np.isnan(got)  # not the env's cap, sensing_radius - r
    else:
        # the episode's minimum, the last step's (replaced by the auto-reset) included
        assert np.isfinite(got) and got <= min(clear)


def test_termination_by_collision_is_not_flagged_as_truncation():
    v = make_vec_env("formation_obstacles", 1, seed=0)
    n = v.n_agents
    v.reset()
    # body 0 starts 0.3 outside obstacle 0's surface (r = 0.2) and drives straight at it
    p, R = v.sim.p[0].copy(), np.tile(np.eye(3), (n, 1, 1))
    o = v.config.obstacles[0]
    p[0] = o[:3] + np.array([o[3] + 0.3, 0.0, 0.0])
    v.sim.reset(positions=p, rotations=R, env_ids=[0])
    act = np.zeros((n, v.action_size), np.float32)
    act[0, 0] = -1.0
    for _ in range(10):
        obs, rew, dones, infos = v.step(act)
        if dones.any():
            break
    assert dones.all()
    assert all(info["TimeLimit.truncated"] is False for info in infos)
    assert all(info["is_success"] is False for info in infos)
    assert infos[0]["metrics"]["collided"] == 1.0
    assert infos[0]["episode"]["l"] < v.config.max_steps


def test_same_seed_same_trajectory_and_seed_takes_effect_at_next_reset():
    def run(seed_call=None):
        v = make_vec_env("crowd", 2, seed=3, max_steps=20)
        if seed_call is not None:
            v.seed(seed_call)
        obs = [v.reset()]
        rng = np.random.default_rng(1)
        for _ in range(30):  # crosses an auto-reset
            o, r, d, _ = v.step(rng.uniform(-1, 1, (v.num_envs, v.action_size)))
            obs.append(o.copy())
        return np.array(obs)

    a, b = run(), run()
    assert np.array_equal(a, b)
    assert np.array_equal(run(3), a)  # seed(3) is the constructor's seed
    c = run(11)
    assert not np.array_equal(c[0], a[0])
    assert np.array_equal(c[0][16:], run(12)[0][:16])  # env 1 of seed 11 is env 0 of seed 12
    v = make_vec_env("crowd", 2, seed=11)
    w = make_vec_env("crowd", 2, seed=0)
    seeds = w.seed(11)
    assert seeds == [11] * 16 + [12] * 16
    assert np.array_equal(v.reset(), w.reset())


def test_per_step_figures_read_from_the_batch_are_the_parallel_envs_infos():
    """README: between episode ends the infos are empty, and env e's current SPEC 7 figures are
    venv.sim.e_p[e], e_R[e] and clearance[e], the ParallelEnv's infos of the same seed and step."""
    v = make_vec_env("formation_obstacles", 2, seed=5)
    n = v.n_agents
    envs = [rigid_body_sync_v0.parallel_env("formation_obstacles") for _ in range(2)]
    for e, env in enumerate(envs):
        env.reset(seed=5 + e)
    v.reset()
    rng = np.random.default_rng(0)
    for _ in range(5):
        a = rng.uniform(-1, 1, (v.num_envs, v.action_size)).astype(np.float32)
        _, _, dones, infos = v.step(a)
        assert not dones.any() and all(i == {} for i in infos)
        for e, env in enumerate(envs):
            *_, info = env.step({x: a[e * n + i] for i, x in enumerate(env.possible_agents)})
            first = info[env.possible_agents[0]]
            assert (v.sim.e_p[e], v.sim.e_R[e]) == (first["position_error"],
                                                     first["attitude_error"])
            assert [info[x]["min_clearance"] for x in env.possible_agents] == \
                v.sim.clearance[e].tolist()
    assert v.get_attr("sim")[0] is v.sim


def test_attribute_access_acts_on_the_shared_batched_env():
    v = make_vec_env("sync", 2)
    N = v.num_envs
    assert v.get_attr("config") == [v.config] * N
    assert v.get_attr("n_agents", indices=[0, 3]) == [4, 4]
    assert v.env_is_wrapped(object) == [True] * N  # Monitor's base classes: Monitor is one
    assert v.env_method("seed", 5) == [v.seed(5)] * N
    assert v.env_method("get_attr", "n_agents", indices=[1]) == [[4] * N]  # reads: any slots
    for name in ("seed", "reset"):  # for some slots it would act on every env: refused
        t = v.sim.t.copy()
        with pytest.raises(ValueError, match=f"env_method: every slot shares one batched env; "
                                             f"call '{name}' for all slots"):
            v.env_method(name, indices=[1])
        np.testing.assert_array_equal(v.sim.t, t)
    v.set_attr("action_filter", None)
    with pytest.raises(ValueError, match="every slot"):
        v.set_attr("action_filter", None, indices=[0])
    with pytest.raises(AttributeError):
        v.set_attr("no_such_thing", 1)
    with pytest.raises(AttributeError):
        v.get_attr("no_such_thing")


def test_out_of_range_indices_raise_index_error_naming_the_index_and_num_envs():
    from stable_baselines3.common.vec_env import DummyVecEnv

    v = make_vec_env("sync", 2)
    N = v.num_envs
    with pytest.raises(IndexError):  # what SB3's own vec env does
        DummyVecEnv([lambda: __import__("gymnasium").make("CartPole-v1")]).get_attr(
            "render_mode", indices=[99])
    calls = {"get_attr": lambda i: v.get_attr("render_mode", indices=i),
             "set_attr": lambda i: v.set_attr("action_filter", None, indices=i),
             "env_method": lambda i: v.env_method("seed", 1, indices=i),
             "env_is_wrapped": lambda i: v.env_is_wrapped(object, indices=i)}
    for name, call in calls.items():
        for bad in ([99], 99, [0, N], -N - 1, np.int64(N)):
            with pytest.raises(IndexError, match=rf"{name}: index {int(np.ravel(bad)[-1])} is "
                                                 rf"out of range for num_envs = {N}"):
                call(bad)
        with pytest.raises(TypeError, match=f"{name}: indices must be"):
            call([1.5])
    assert v.get_attr("n_agents", indices=[-1, np.int64(0)]) == [4, 4]  # in range, as a list's
    assert v.get_attr("n_agents", indices=[]) == []


@pytest.mark.parametrize("name", ["batch_size", "n_agents", "config", "num_envs", "slots",
                                  "action_size", "observation_space", "render_mode", "sim"])
def test_set_attr_refuses_structural_attributes_naming_them_and_changes_nothing(name):
    v = make_vec_env("sync", 2)
    v.reset()
    before = getattr(v, name)
    with pytest.raises(AttributeError, match=rf"set_attr: '{name}' is fixed.*settable: "
                                             rf"\['action_filter'\]"):
        v.set_attr(name, 5)
    assert getattr(v, name) is before
    obs, *_ = v.step(np.zeros((8, 6)))  # the shapes it was built with
    assert obs.shape == (8, v.observation_space.shape[0])


def test_seed_errors_name_seed_and_seed_returns_the_python_int_seeds_each_env_uses():
    v = make_vec_env("sync", 3)
    n = v.n_agents
    for bad in (-1, 2.0, True, "1"):
        with pytest.raises(ValueError, match=r"^seed: seed must be an integer >= 0"):
            v.seed(bad)
    assert v._pending_seed is None  # nothing set on error
    top = np.uint64(2**64 - 1)
    seeds = v.seed(top)
    assert seeds == [2**64 - 1] * n + [2**64] * n + [2**64 + 1] * n
    assert all(type(s) is int for s in seeds)
    obs = v.reset()
    for e in range(3):  # env e restarts from the seed seed() returned for its slots
        sim = BatchSim(v.config, num_envs=1)
        sim.reset(seeded_rng(seeds[e * n]))
        assert np.array_equal(obs[e * n:(e + 1) * n], sim.obs[0])
    assert v.seed(7) == [7] * n + [8] * n + [9] * n


def test_mixed_constraints_are_refused_with_the_bodies_named():
    with pytest.raises(ValueError, match="parameter sharing.*body_0"):
        make_vec_env("nonholonomic", 2, constraints=[0, 1, 2, 1, 0])


class _Unconvertible:
    def __array__(self, dtype=None, copy=None):
        raise RuntimeError("Can't call numpy() on Tensor that requires grad")


@pytest.mark.parametrize("bad", ["nan", "shape", "type", "unconvertible", "beyond float64"])
def test_bad_actions_raise_and_change_nothing(bad):
    v = make_vec_env("sync", 2, seed=0)
    v.reset()
    p0, t0 = v.sim.p.copy(), v.sim.t.copy()
    act = np.zeros((v.num_envs, v.action_size), np.float32)
    if bad == "nan":
        act[5, 2] = np.nan
        match = r"slot 5 \(env 1, body_1\)"
    elif bad == "shape":
        act = act[:, :3]
        match = "shape"
    elif bad == "type":
        act = act.astype(str)
        match = r"real numbers .*got <U\d+ \(8, 6\)"
    elif bad == "beyond float64":  # finite as given, inf once cast (where numpy has them)
        if np.finfo(np.longdouble).max <= np.finfo(np.float64).max:
            pytest.skip("this numpy's long double is float64")
        act = act.astype(np.longdouble)
        act[5, 2] = np.longdouble("1e400")
        match = r"slot 5 \(env 1, body_1\) must be finite in float64 .*got \[0\.0, 0\.0, 1e\+400,"
    else:  # its own conversion raises (a torch tensor that requires grad)
        act = _Unconvertible()
        match = "real numbers .*got a _Unconvertible that numpy cannot read"
    with pytest.raises(ValueError, match=match):
        v.step(act)
    assert np.array_equal(v.sim.p, p0) and np.array_equal(v.sim.t, t0)
    v.step(np.zeros((v.num_envs, v.action_size)))  # still usable


@pytest.mark.parametrize("make", ["sb3", "gymnasium"])
@pytest.mark.parametrize("bad", ["nan", "inf in a padding column", "shape", "strings"])
def test_a_bad_action_filter_output_raises_naming_the_slot_and_changes_nothing(make, bad):
    """The filter's output is checked as the policy's actions are: a NaN would otherwise give
    NaN observations and rewards, and a wrong shape would be read out of bounds."""
    def f(obs, padded):
        out = padded.copy()
        if bad == "nan":
            out[1, 2, 0] = np.nan
        elif bad == "inf in a padding column":
            out[0, 3, 5] = np.inf
        elif bad == "shape":
            out = out[:, :, :3]
        else:
            out = out.astype(str)
        return out

    if make == "sb3":
        v = make_vec_env("nonholonomic", 2, seed=0, action_filter=f)
        v.reset()
    else:
        from training import make_gym_vec_env

        v = make_gym_vec_env("nonholonomic", 2, seed=0, action_filter=f)
        v.reset(seed=0)
    n = v.n_agents
    p0, t0 = v.sim.p.copy(), v.sim.t.copy()
    match = {"nan": rf"slot {n + 2} \(env 1, body_2\)", "inf in a padding column":
             r"slot 3 \(env 0, body_3\)", "shape": r"shape \(2, 5, 6\)",
             "strings": "real numbers"}[bad]
    with pytest.raises(ValueError, match=match):
        v.step(np.zeros((v.num_envs, v.action_size)))
    assert np.array_equal(v.sim.p, p0) and np.array_equal(v.sim.t, t0)


@pytest.mark.parametrize("make", ["sb3", "gymnasium"])
def test_construction_refuses_human_rendering_and_a_filter_that_is_not_callable(make):
    if make == "sb3":
        build = make_vec_env
    else:
        from training import make_gym_vec_env as build
    with pytest.raises(ValueError, match="render_mode must be None or 'rgb_array'"):
        build("sync", 2, render_mode="human")
    with pytest.raises(TypeError, match="action_filter must be a callable"):
        build("sync", 2, action_filter=5)
    if make == "sb3":
        v = build("sync", 2)
        with pytest.raises(TypeError, match="action_filter must be a callable"):
            v.set_attr("action_filter", "not a function")


@pytest.mark.parametrize("bad", [dict(num_envs=0), dict(num_envs=2.5), dict(seed=-1),
                                 dict(seed=True)])
def test_bad_construction_arguments_raise(bad):
    kw = {"num_envs": 2, "seed": 0, **bad}
    with pytest.raises(ValueError, match="num_envs|seed"):
        make_vec_env("sync", kw.pop("num_envs"), **kw)


@pytest.mark.parametrize("typo, meant", [("render_mod", "render_mode"), ("num_env", "num_envs"),
                                         ("sead", "seed"), ("action_filer", "action_filter")])
def test_a_misspelt_constructor_argument_is_named_as_an_argument(typo, meant):
    """Not as the nearest config field (render_mod used to suggest reward_mode)."""
    with pytest.raises(KeyError, match=f"'{typo}'; did you mean the argument '{meant}'"):
        make_vec_env("sync", 2, **{typo: 1})


def test_get_images_renders_every_env():
    pytest.importorskip("matplotlib")
    v = make_vec_env("formation_obstacles", 2, render_mode="rgb_array")
    v.reset()
    imgs = v.get_images()
    assert len(imgs) == 2 and imgs[0].ndim == 3 and imgs[0].shape[2] == 3
    assert v.render().shape[2] == 3  # SB3 tiles them
    v.close()


def test_a_vec_env_that_has_rendered_copies_and_pickles():
    """Renderers hold matplotlib figures, which do not pickle: a copy of a vec env that has
    rendered (SB3 or Gymnasium) draws the same frame anew and steps on as the original does."""
    import copy
    import pickle

    from training import make_gym_vec_env
    pytest.importorskip("matplotlib")
    for gym in (False, True):
        v = make_gym_vec_env("sync", 2, render_mode="rgb_array") if gym else \
            make_vec_env("sync", 2, render_mode="rgb_array")
        obs0 = v.reset()[0] if gym else v.reset()
        frames = (lambda x: x.render()) if gym else (lambda x: x.get_images())
        first = frames(v)
        copies = (copy.deepcopy(v), pickle.loads(pickle.dumps(v)))
        act = np.random.default_rng(0).uniform(-1, 1, (v.num_envs, 6)).astype(np.float32)
        ref = v.step(act)[0]
        for w in copies:
            assert all(np.array_equal(a, b) for a, b in zip(first, frames(w)))
            out = w.step(act)[0]
            assert np.array_equal(out, ref) and not np.array_equal(out, obs0)
            w.close()
        v.close()


def test_supersuit_recipe_runs_on_the_parallel_env():
    """What many users try first. SuperSuit's markov vector env drops truncation: on a time
    limit its infos carry no ``TimeLimit.truncated`` (docs/RESULTS.md says so)."""
    ss = pytest.importorskip("supersuit")
    from stable_baselines3 import PPO

    env = rigid_body_sync_v0.parallel_env("sync", max_steps=5)
    venv = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(env), 2, num_cpus=0,
                                 base_class="stable_baselines3")
    assert venv.num_envs == 8
    venv.reset()
    for _ in range(5):
        obs, rew, dones, infos = venv.step(np.zeros((8, 6), np.float32))
    assert dones.all() and "terminal_observation" in infos[0]
    from stable_baselines3.common.logger import Logger

    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=32, n_epochs=1)
    model.set_logger(Logger(folder=None, output_formats=[]))  # SB3's default makes a /tmp folder
    model.learn(64)


#: a ring start that validates but often cannot be drawn: bodies 0.74 apart at most ~0.77
# a start drawn for it is valid with probability ~0.19 % (20,000 draws), so that a reset's 1,000
# tries fail ~16 % of seeds
_FRAGILE = dict(n_agents=8, graph="ring", collisions=True, collision_radius=0.8,
                avoidance_radius=1.6, offsets="circle", formation_spacing=1.6, init="ring",
                init_radius=1.0, init_jitter=0.3, max_steps=3)


def _vec_state(v):
    """Everything a step or a restart may change, copied."""
    kept = [a.copy() for a in v.sim._state_arrays()]
    kept += [v._returns.copy(), v._min_clear.copy(), v._first_sync.copy(),
             getattr(v, "_waiting", np.zeros(1, bool)).copy()]
    return kept, [g.bit_generator.state for g in v._rngs]


@pytest.mark.parametrize("make", ["sb3", "gymnasium next_step", "gymnasium same_step"])
def test_a_step_whose_auto_reset_cannot_draw_a_start_raises_and_changes_nothing(make):
    """An env's restart that finds no valid start in 1,000 tries raises from ``step``; the step is
    undone (every env's state, the episode records and the generators), so the same step fails
    again the same way instead of leaving envs stepped, or ended and never restarted."""
    from gymnasium.vector import AutoresetMode

    from training import make_gym_vec_env

    def build(seed):
        if make == "sb3":
            v = make_vec_env("sync", 3, seed=seed, **_FRAGILE)
            v.reset()
            return v, lambda a: v.step(a)
        mode = AutoresetMode.NEXT_STEP if "next" in make else AutoresetMode.SAME_STEP
        v = make_gym_vec_env("sync", 3, seed=seed, autoreset_mode=mode, **_FRAGILE)
        v.reset(seed=seed)
        return v, lambda a: v.step(a)

    failed = 0
    for seed in range(40):
        if failed == 3:  # a failed restart costs its 1,000 tries (~0.3 s)
            break
        try:
            v, step = build(seed)
        except ValueError:
            continue  # the first reset found no start: not the case under test
        zero = np.zeros((v.num_envs, v.action_size))
        for _ in range(8):
            before = _vec_state(v)
            try:
                step(zero)
            except ValueError as err:
                assert "could not draw valid initial poses" in str(err)
                assert "the step was undone" in str(err) and "another seed" in str(err)
                after = _vec_state(v)
                assert after[1] == before[1]  # the generators
                assert all(np.array_equal(a, b) for a, b in zip(after[0], before[0]))
                with pytest.raises(ValueError, match="could not draw"):
                    step(zero)  # the same draws again
                failed += 1
                break
    assert failed >= 3  # the config fails often enough for this to test something


@pytest.mark.parametrize("make", ["sb3", "gymnasium"])
def test_a_seeded_reset_that_cannot_draw_a_start_changes_nothing(make):
    """``reset`` with a new seed whose starts cannot be drawn raises and keeps the batch, each
    env's stream and the base seed as they were (SB3's ``seed()`` stays pending, as set)."""
    from training import make_gym_vec_env

    v = make_vec_env("sync", 3, seed=0, **_FRAGILE) if make == "sb3" else \
        make_gym_vec_env("sync", 3, seed=0, **_FRAGILE)

    def reset(seed):
        if make == "sb3":
            v.seed(seed)
            v.reset()
        else:
            v.reset(seed=seed)

    works = []
    for seed in range(60):  # which seeds' resets work, until one of each
        if True in works and False in works:
            break
        try:
            reset(seed)
            works.append(True)
        except ValueError:
            works.append(False)
        v._pending_seed = None  # SB3 keeps a seed set by seed() for the next reset: drop it
    assert works.count(True) >= 1 and works.count(False) >= 1
    reset(works.index(True))
    bad = works.index(False)
    before = _vec_state(v), v._base_seed
    with pytest.raises(ValueError, match="could not draw"):
        reset(bad)
    after = _vec_state(v), v._base_seed
    assert after[0][1] == before[0][1] and after[1] == before[1]
    assert all(np.array_equal(a, b) for a, b in zip(after[0][0], before[0][0]))


def test_rewards_beyond_float32_saturate_instead_of_becoming_inf():
    """SB3 keeps float32 rewards: one of -6e38 (weights and a world at their config bounds) is
    -3.4e38 there, not -inf."""
    over = dict(n_agents=2, graph="complete", graph_weight=1e9, reward_scale=1e9, dt=1000.0,
                v_max=1e-3, w_max=1.0, max_steps=10, init="ring", init_radius=6e8)
    env = rigid_body_sync_v0.parallel_env("sync", **over)
    env.reset(seed=0)
    _, r, *_ = env.step({a: np.zeros(6) for a in env.agents})
    assert min(r.values()) < -float(np.finfo(np.float32).max)  # the case: beyond float32
    v = make_vec_env("sync", 1, seed=0, **over)
    v.reset()
    _, rew, _, _ = v.step(np.zeros((2, 6), np.float32))
    assert rew.dtype == np.float32 and np.isfinite(rew).all()
    assert rew.min() == -np.finfo(np.float32).max


@pytest.mark.parametrize("make", ["sb3", "gymnasium", "core"])
def test_bool_actions_are_zeros_and_ones_as_in_the_parallel_env(make):
    """Every entry point takes the same dtypes: bool actions are 0/1 in each, as in the
    ParallelEnv."""
    from training import make_gym_vec_env

    env = rigid_body_sync_v0.parallel_env("sync")
    obs, _ = env.reset(seed=4)
    acts = np.random.default_rng(0).uniform(size=(env.num_agents, 6)) < 0.5
    obs, *_ = env.step(dict(zip(env.agents, acts)))
    want = np.stack([obs[a] for a in env.possible_agents])
    if make == "core":
        sim = BatchSim(env.unwrapped.config, 1)
        sim.reset(seeded_rng(4))
        sim.step(acts[None])
        got = sim.obs[0]
    else:
        v = make_vec_env("sync", 1, seed=4) if make == "sb3" else make_gym_vec_env("sync", 1,
                                                                                   seed=4)
        v.reset() if make == "sb3" else v.reset(seed=4)
        out = v.step(acts)
        got = out[0]
    assert np.array_equal(got, want)


def _pose(v):
    """A valid start of ``formation_obstacles`` (a ring), not the one the seeds draw."""
    env = rigid_body_sync_v0.parallel_env(v.scenario)
    env.reset(seed=12345)
    return env.unwrapped._sim.p[0].copy(), env.unwrapped._sim.R[0].copy()


def test_set_options_gives_every_env_that_start_once_as_the_parallel_env_does():
    E, seed = 3, 7
    v = make_vec_env("formation_obstacles", E, seed=seed)
    n = v.n_agents
    P, R = _pose(v)
    v.set_options({"positions": P})  # rotations drawn from each env's stream
    obs = v.reset()
    for e in range(E):
        env = rigid_body_sync_v0.parallel_env("formation_obstacles")
        ref, _ = env.reset(seed=seed + e, options={"positions": P})
        np.testing.assert_array_equal(obs[e * n:(e + 1) * n],
                                      np.stack([ref[a] for a in env.possible_agents]))
        np.testing.assert_array_equal(v.sim.p[e], P)
    v.reset()  # used once: the next start is drawn again
    assert not np.array_equal(v.sim.p[0], P)
    # one per env, as a list over the slots: env 1 posed, the others drawn
    v.seed(seed)
    v.set_options([{} for _ in range(n)] + [{"positions": P, "rotations": R}] * n
                  + [{} for _ in range(n)])
    v.reset()
    np.testing.assert_array_equal(v.sim.p[1], P)
    np.testing.assert_array_equal(v.sim.R[1], R)
    w = make_vec_env("formation_obstacles", E, seed=seed)
    w.reset()
    np.testing.assert_array_equal(v.sim.p[[0, 2]], w.sim.p[[0, 2]])


def test_bad_set_options_raise_and_change_nothing():
    E = 2
    v = make_vec_env("formation_obstacles", E, seed=3)
    n = v.n_agents
    v.reset()
    P, _ = _pose(v)
    kept = [a.copy() for a in v.sim._state_arrays()]
    inside = P.copy()
    inside[2] = v.config.obstacles[0][:3]  # body 2 at an obstacle's centre
    bad = [({"positions": inside}, "reset options"),
           ({"positons": P}, "did you mean 'positions'"),
           ([{"positions": P}] * (n - 1) + [{"positions": P.copy()}] + [{}] * n,
            "the options of env 0's slots 0..5 differ"),
           # env 0's pose is valid and applied first, env 1's is not: both put back
           ([{"positions": P}] * n + [{"positions": inside}] * n, "reset options")]
    for options, match in bad:
        v.set_options(options)
        with pytest.raises((ValueError, KeyError), match=match):
            v.reset()
        for mine, old in zip(v.sim._state_arrays(), kept):
            np.testing.assert_array_equal(mine, old)
    v.set_options(None)
    v.reset()  # the streams were not advanced by the failed resets
    w = make_vec_env("formation_obstacles", E, seed=3)
    w.reset()
    w.reset()
    np.testing.assert_array_equal(v.sim.p, w.sim.p)


def test_vec_env_defaults_to_one_thread_and_names_itself_in_thread_errors():
    assert make_vec_env("sync", 2).sim.threads == 1
    assert make_vec_env("sync", 2, threads=None).sim.threads >= 1
    with pytest.raises(ValueError, match="^make_vec_env: threads"):
        make_vec_env("sync", 2, threads=10**6)


def test_step_wait_without_step_async_says_so():
    v = make_vec_env("sync", 2)
    v.reset()
    with pytest.raises(ValueError, match="call step_async"):
        v.step_wait()
    v.step_async(np.zeros((v.num_envs, v.action_size)))
    v.step_wait()
    with pytest.raises(ValueError, match="call step_async"):  # actions are used once
        v.step_wait()


def test_metadata_carries_the_render_fps():
    v = make_vec_env("sync", 1)
    env = rigid_body_sync_v0.parallel_env("sync")
    assert v.metadata["render_fps"] == env.metadata["render_fps"]


def test_evaluate_policy_counts_episodes_from_the_monitor_records_without_warning():
    import warnings

    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    v = make_vec_env("sync", 2, seed=0, max_steps=5)
    assert v.env_is_wrapped(Monitor) == [True] * v.num_envs
    assert v.env_is_wrapped(BatchSim) == [False] * v.num_envs

    class Zero:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.zeros((len(obs), v.action_size), np.float32), None

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # "not wrapped with a Monitor" would raise
        rewards, lengths = evaluate_policy(Zero(), v, n_eval_episodes=v.num_envs,
                                           return_episode_rewards=True)
    assert lengths == [5] * v.num_envs
    ref = parallel_rollout("sync", 0, np.zeros((5, 4, v.action_size)), max_steps=5)[1]
    np.testing.assert_allclose(sorted(rewards[:4]), sorted(ref.sum(axis=0)), rtol=1e-6)


def _formation_at_obstacle(cfg, gap):
    """A synchronized start of ``formation_obstacles``: the bodies in formation (``p_i = c -
    offset_i``, so every ``z_i = p_i + offset_i`` is ``c``; attitudes the identity), body 0 on the
    +x side of obstacle 0 with clearance ``gap`` (surface distance ``r + gap``) and the others
    farther out. Driven at -v_max along x (``dt * v_max`` = 0.05 a step) the formation moves
    rigidly: it stays synchronized and body 0 hits the obstacle at the first step whose clearance
    would be <= 0."""
    o = cfg.obstacles[0]
    p0 = o[:3] + np.array([o[3] + cfg.collision_radius + gap, 0.0, 0.0])
    P = p0 + cfg.offsets[0] - cfg.offsets
    return P, np.tile(np.eye(3), (cfg.n_agents, 1, 1))


def _along_x(v, speed):
    """Every body's action: ``speed`` (in [-1, 1]) times v_max along its body x (world x here)."""
    act = np.zeros((v.num_envs, v.action_size), np.float32)
    act[:, 0] = speed
    return act


def test_an_episodes_min_clearance_is_its_lowest_not_its_last():
    """metrics["min_clearance"] at the episode's end is the minimum over the episode (its start
    and every step) of the ParallelEnv's per-step min_clearance for the same start and actions:
    here the bodies approach an obstacle for two steps and recede for three, so the minimum is
    mid-episode and the last step's clearance is larger."""
    T = 5
    v = make_vec_env("formation_obstacles", 1, seed=2, max_steps=T)
    n = v.n_agents
    P, R = _formation_at_obstacle(v.config, 0.125)
    v.set_options({"positions": P, "rotations": R})
    v.reset()
    acts = [_along_x(v, -1.0)] * 2 + [_along_x(v, 1.0)] * 3
    for a in acts:
        _, _, dones, infos = v.step(a)
    assert dones.all() and infos[0]["TimeLimit.truncated"] is True  # no collision on the way
    env = rigid_body_sync_v0.parallel_env("formation_obstacles", max_steps=T)
    _, info = env.reset(seed=2, options={"positions": P, "rotations": R})
    clear = [min(i["min_clearance"] for i in info.values())]
    for a in acts:
        *_, info = env.step(dict(zip(env.possible_agents, a[:n])))
        clear.append(min(i["min_clearance"] for i in info.values()))
    got = infos[0]["metrics"]["min_clearance"]
    assert got == min(clear) == pytest.approx(0.025)  # body 0 after the second step
    assert clear[-1] > got + 0.1  # the last step's is not the episode's


def test_a_second_episode_in_a_slot_reports_its_own_first_sync_time():
    """first_sync_time is per episode: after the auto-reset, the next episode of the same env
    slot starts its own record. Episode 1 starts synchronized (0 s); episode 2, drawn from the
    stream and held still, never synchronizes (NaN), not episode 1's 0 s."""
    v = make_vec_env("sync", 1, seed=0, max_steps=2)
    n = v.n_agents
    v.set_options({"positions": np.zeros((n, 3)), "rotations": np.tile(np.eye(3), (n, 1, 1))})
    v.reset()
    zero = np.zeros((n, v.action_size), np.float32)
    ends = []
    for _ in range(4):
        _, _, dones, infos = v.step(zero)
        if dones.any():
            ends.append(infos[0]["metrics"])
    assert len(ends) == 2
    assert ends[0]["first_sync_time"] == 0.0 and ends[0]["success"] == 1.0
    assert ends[1]["success"] == 0.0 and ends[1]["e_p"] > v.config.eps_p  # never synchronized
    assert np.isnan(ends[1]["first_sync_time"])


def test_a_start_already_synchronized_reports_first_sync_time_zero():
    """A start that is synchronized at t = 0 (every body at one pose, given by set_options)
    reports first_sync_time 0.0 s, not NaN (never) nor the first step's dt."""
    v = make_vec_env("sync", 1, seed=0, max_steps=3)
    n = v.n_agents
    v.set_options({"positions": np.zeros((n, 3)), "rotations": np.tile(np.eye(3), (n, 1, 1))})
    v.reset()
    assert v.sim.synchronized[0]
    for _ in range(3):
        _, _, dones, infos = v.step(np.zeros((n, v.action_size), np.float32))
    assert dones.all()
    assert infos[0]["metrics"]["first_sync_time"] == 0.0


def test_an_episode_that_ends_synchronized_in_a_collision_is_no_success():
    """is_success (SPEC 7) needs synchronized at the end *and* no collision: the formation,
    synchronized throughout, drives rigidly into an obstacle; the episode ends synchronized and
    collided, and is no success for any body."""
    v = make_vec_env("formation_obstacles", 1, seed=0)
    P, R = _formation_at_obstacle(v.config, 0.125)
    v.set_options({"positions": P, "rotations": R})
    v.reset()
    assert v.sim.synchronized[0]
    for _ in range(3):  # clearance 0.125, 0.075, 0.025, then -0.025: a hit at step 3
        _, _, dones, infos = v.step(_along_x(v, -1.0))
    assert dones.all()
    m = infos[0]["metrics"]
    assert m["collided"] == 1.0 and m["length"] == 3
    assert m["e_p"] < v.config.eps_p and m["e_R"] < v.config.eps_R  # synchronized at the end
    assert all(info["is_success"] is False for info in infos) and m["success"] == 0.0


@pytest.mark.parametrize("make", ["sb3", "gymnasium"])
def test_a_collision_at_the_time_limit_is_a_termination_only(make):
    """A collision in step max_steps ends the episode by termination: SB3's
    TimeLimit.truncated is False (PPO must not bootstrap there); Gymnasium's terminated is True
    and truncated False, for every slot of the env."""
    from training import make_gym_vec_env

    T = 3  # the formation hits the obstacle in step 3
    build = make_vec_env if make == "sb3" else make_gym_vec_env
    v = build("formation_obstacles", 1, seed=0, max_steps=T)
    P, R = _formation_at_obstacle(v.config, 0.125)
    if make == "sb3":
        v.set_options({"positions": P, "rotations": R})
        v.reset()
    else:
        v.reset(seed=0, options={"positions": P, "rotations": R})
    for t in range(T):
        out = v.step(_along_x(v, -1.0))
        ended = out[2] if make == "sb3" else out[2] | out[3]
        assert ended.all() == (t == T - 1)
    infos = out[-1]
    if make == "sb3":
        assert all(info["TimeLimit.truncated"] is False for info in infos)
        assert infos[0]["metrics"]["collided"] == 1.0 and infos[0]["metrics"]["length"] == T
    else:
        _, _, terminated, truncated, infos = out
        assert terminated.all() and not truncated.any()
        assert infos["metrics"]["collided"][0] == 1.0 and infos["metrics"]["length"][0] == T


def test_seed_is_used_by_one_reset_and_the_next_continues_the_stream():
    """seed(s) applies to the next reset() only: that start is a fresh vec env of seed s's
    first, and the reset after it continues the stream (a fresh one's second start), not s
    again."""
    v = make_vec_env("sync", 2, seed=0)
    v.reset()
    v.seed(3)
    a, b = v.reset(), v.reset()
    w = make_vec_env("sync", 2, seed=3)
    assert np.array_equal(a, w.reset())
    assert np.array_equal(b, w.reset())
    assert not np.array_equal(a, b)
