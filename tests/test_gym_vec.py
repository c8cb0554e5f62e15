"""The Gymnasium vector env over the batched core (training/gym_vec.py), against Gymnasium's own
checks and wrappers and against the SB3 vector env it shares its logic with."""
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.utils.passive_env_checker import check_obs, check_space
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space
from gymnasium.wrappers.vector import DictInfoToList, RecordEpisodeStatistics

from envs import rigid_body_sync_v0
from training import make_gym_vec_env
from training.gym_vec import ENV_ID


def actions_for(env, T, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1, 1, (T, env.num_envs, env.action_size))


def test_slot_e_n_plus_i_is_body_i_of_env_e_and_env_e_starts_as_seed_plus_e():
    E, seed, T = 3, 40, 6
    env = make_gym_vec_env("formation_obstacles", E, seed=seed)
    n = env.n_agents
    obs, _ = env.reset()
    acts = actions_for(env, T)
    got = [obs]
    for t in range(T):
        got.append(env.step(acts[t])[0])
    for e in range(E):
        ref = rigid_body_sync_v0.parallel_env("formation_obstacles")
        o, _ = ref.reset(seed=seed + e)
        agents = ref.possible_agents
        assert np.array_equal(got[0][e * n:(e + 1) * n], np.stack([o[a] for a in agents]))
        for t in range(T):
            o, *_ = ref.step(dict(zip(agents, acts[t][e * n:(e + 1) * n])))
            assert np.array_equal(got[t + 1][e * n:(e + 1) * n], np.stack([o[a] for a in agents]))


def test_same_step_mode_equals_the_sb3_vec_env_step_for_step():
    pytest.importorskip("stable_baselines3")
    from training import make_vec_env

    kw = dict(seed=5, max_steps=7, reward_mode="log_progress")
    g = make_gym_vec_env("crowd", 2, autoreset_mode=AutoresetMode.SAME_STEP, **kw)
    s = make_vec_env("crowd", 2, **kw)
    assert np.array_equal(g.reset()[0], s.reset())
    ends = 0
    for a in actions_for(g, 20):  # crosses two auto-resets
        o, r, term, trunc, info = g.step(a)
        o2, r2, d2, info2 = s.step(a)
        assert np.array_equal(o, o2) and np.array_equal(r.astype(np.float32), r2)
        assert np.array_equal(term | trunc, d2)
        for k in np.flatnonzero(d2):
            ends += 1
            assert np.array_equal(info["final_obs"][k], info2[k]["terminal_observation"])
            assert trunc[k] == info2[k]["TimeLimit.truncated"]
            assert info["episode"]["r"][k] == info2[k]["episode"]["r"]
            assert info["episode"]["l"][k] == info2[k]["episode"]["l"]
            assert info["is_success"][k] == info2[k]["is_success"]
            if "metrics" in info2[k]:
                for key, value in info2[k]["metrics"].items():
                    assert info["metrics"]["_" + key][k]
                    np.testing.assert_equal(info["metrics"][key][k], value)
    assert ends == 2 * g.num_envs


def test_next_step_mode_returns_the_same_starts_one_step_later():
    kw = dict(seed=9, max_steps=4)
    nxt = make_gym_vec_env("sync", 2, **kw)
    same = make_gym_vec_env("sync", 2, autoreset_mode="SameStep", **kw)
    nxt.reset()
    same.reset()
    zeros = np.zeros((nxt.num_envs, nxt.action_size))
    for _ in range(4):
        o, r, term, trunc, _ = nxt.step(zeros)
        o2, r2, *_ , info2 = same.step(zeros)
    assert trunc.all() and not term.any()
    assert np.array_equal(o, np.stack(info2["final_obs"]))
    o, r, term, trunc, info = nxt.step(np.full_like(zeros, np.float64(0.5)))  # ignored
    assert np.array_equal(o, o2) and not (term | trunc).any() and not r.any() and info == {}
    assert np.array_equal(nxt.step(zeros)[0], same.step(zeros)[0])


def same(a, b) -> bool:
    """``a`` and ``b`` hold the same data: types, keys, shapes, dtypes and values (NaN equal)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, np.ndarray):
        if a.shape != b.shape or a.dtype != b.dtype:
            return False
        if a.dtype == object:
            return all(same(x, y) for x, y in zip(a, b))
        return np.array_equal(a, b, equal_nan=a.dtype.kind in "fc")
    return a == b


class BodyEnv(gym.Env):
    """Body ``i`` of a one-env SB3 vec env as a single Gymnasium env, giving that slot's own step
    info: what Gymnasium's ``SyncVectorEnv`` batches. Body 0 steps the shared vec env with
    ``shared["actions"]`` (set before each vector step); the others read its result."""

    def __init__(self, shared: dict, i: int):
        self.shared, self.i = shared, i
        self.observation_space = shared["venv"].observation_space
        self.action_space = shared["venv"].action_space

    def reset(self, *, seed=None, options=None):
        sh = self.shared
        if self.i == 0 and "step" not in sh:  # the first reset; later ones follow an end
            sh["obs"] = sh["venv"].reset()
        return sh["obs"][self.i], {}

    def step(self, action):
        sh = self.shared
        if self.i == 0:
            sh["obs"], sh["rewards"], sh["dones"], sh["step"] = sh["venv"].step(sh["actions"])
        info = dict(sh["step"][self.i])
        reward = float(sh["rewards"][self.i])
        if not sh["dones"][self.i]:
            return sh["obs"][self.i], reward, False, False, info
        last = info.pop("terminal_observation")
        truncated = info.pop("TimeLimit.truncated")
        return last, reward, not truncated, truncated, info


def test_same_step_infos_are_gymnasium_sync_vector_envs_over_the_bodies(monkeypatch):
    """``final_obs`` / ``final_info`` and their masks equal, on every step, what Gymnasium's own
    ``SyncVectorEnv`` (SAME_STEP) makes of each body's step info."""
    pytest.importorskip("stable_baselines3")
    from gymnasium.vector import SyncVectorEnv

    from training import make_vec_env
    from training.batch_slots import BatchSlots

    monkeypatch.setattr(BatchSlots, "_elapsed", lambda self: 0.25)  # episode["t"] is wall time
    monkeypatch.setattr(BatchSlots, "_episode_seconds", lambda self, e: 0.25)
    E, seed, kw = 2, 3, dict(max_steps=12)
    g = make_gym_vec_env("formation_obstacles", E, seed=seed,
                         autoreset_mode=AutoresetMode.SAME_STEP, **kw)
    n = g.n_agents
    shared = [{"venv": make_vec_env("formation_obstacles", 1, seed=seed + e, **kw)}
              for e in range(E)]
    ref = SyncVectorEnv([lambda sh=sh, i=i: BodyEnv(sh, i) for sh in shared for i in range(n)],
                        autoreset_mode=AutoresetMode.SAME_STEP)
    assert np.array_equal(g.reset()[0], ref.reset()[0])
    # env 0's body 0 drives into obstacle 0 (a termination); env 1 runs to the time limit
    o = g.config.obstacles[0]
    p = g.sim.p[0].copy()
    p[0] = o[:3] + np.array([o[3] + 0.3, 0.0, 0.0])
    for v in (g, shared[0]["venv"]):
        v.sim.reset(positions=p, rotations=np.tile(np.eye(3), (n, 1, 1)), env_ids=[0])
    act = np.zeros((g.num_envs, g.action_size))
    act[0, 0] = -1.0
    ended = []
    for _ in range(26):
        for e, sh in enumerate(shared):
            sh["actions"] = act[e * n:(e + 1) * n]
        obs, _, term, trunc, infos = g.step(act)
        obs_ref, _, term_ref, trunc_ref, infos_ref = ref.step(act)
        assert np.array_equal(obs, obs_ref)
        assert np.array_equal(term, term_ref) and np.array_equal(trunc, trunc_ref)
        final = {k: v for k, v in infos.items() if "final_" in k}
        assert same(final, infos_ref)  # the reference's other infos are its resets': none
        ended.append((tuple(sorted(set(np.flatnonzero(term | trunc) // n))), term.any()))
        if (term | trunc).any():
            assert same(infos["final_info"]["episode"], infos["episode"])
    # envs ending apart (masks not all True), by collision and by the time limit
    assert ((0,), True) in ended and ((1,), False) in ended


def test_gymnasium_make_vec_builds_it_and_counts_slots():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # make_vec warns of a missing or bad autoreset_mode
        env = gym.make_vec("training.gym_vec:" + ENV_ID, num_envs=12, scenario="sync", seed=2,
                           max_steps=50)
    assert env.num_envs == 12 and env.unwrapped.batch_size == 3
    assert env.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    ref = make_gym_vec_env("sync", 3, seed=2, max_steps=50)
    assert data_equivalence(env.reset(), ref.reset(), exact=True)
    a = actions_for(ref, 1)[0]
    assert data_equivalence(env.step(a), ref.step(a), exact=True)
    with pytest.raises(ValueError, match="multiple of n_agents = 4"):
        gym.make_vec(ENV_ID, num_envs=6, scenario="sync")
    with pytest.raises(KeyError, match="did you mean the argument 'scenario'"):
        gym.make_vec(ENV_ID, num_envs=8, scenaro="sync")


def test_gymnasium_make_of_the_id_says_to_use_make_vec():
    """There is no single-agent env behind the id: gym.make and make_vec's copying modes say
    what to build instead (Gymnasium's own error says only 'entry_point is not specified')."""
    for make in (lambda: gym.make(ENV_ID, scenario="sync"),
                 lambda: gym.make_vec(ENV_ID, num_envs=4, vectorization_mode="sync")):
        with pytest.raises(gym.error.Error, match=r"multi-agent.*gymnasium\.make_vec\("):
            make()


def test_passes_gymnasiums_checks_of_spaces_data_and_determinism():
    """Gymnasium ships no vector-env checker: its env checker's pieces, applied to each call."""
    env = make_gym_vec_env("formation_obstacles", 2, max_steps=5)
    N = env.num_envs
    check_space(env.single_observation_space, "observation", lambda s: None)
    check_space(env.single_action_space, "action", lambda s: None)
    assert env.observation_space == batch_space(env.single_observation_space, N)
    assert env.action_space == batch_space(env.single_action_space, N)
    obs, info = env.reset(seed=123)
    check_obs(obs, env.observation_space, "reset")
    assert isinstance(info, dict)
    first = env.reset(seed=123)
    assert data_equivalence(first, (obs, info), exact=True)  # check_reset_seed_determinism
    assert not data_equivalence(env.reset(seed=124)[0], obs)
    env.reset(seed=123)
    env.action_space.seed(0)
    trace = []
    for _ in range(12):
        out = env.step(env.action_space.sample())
        o, r, term, trunc, inf = out
        check_obs(o, env.observation_space, "step")
        assert r.shape == (N,) and np.issubdtype(r.dtype, np.floating)
        assert term.dtype == np.bool_ and trunc.dtype == np.bool_ and term.shape == (N,)
        assert not np.shares_memory(o, obs)  # check_returned_data_not_reused
        obs = o
        trace.append(out)
    env.reset(seed=123)
    env.action_space.seed(0)
    again = [env.step(env.action_space.sample()) for _ in range(12)]
    # check_step_determinism; the infos hold NaN (never synchronized), equal to itself here
    assert data_equivalence([o[:4] for o in trace], [o[:4] for o in again], exact=True)
    for out in trace + again:  # episode["t"] is wall time
        out[4].get("episode", {}).pop("t", None)
    assert any("episode" in out[4] for out in trace)
    np.testing.assert_equal([o[4] for o in trace], [o[4] for o in again])


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_gymnasiums_episode_statistics_agree_with_the_envs_own(mode):
    import inspect

    if mode is AutoresetMode.SAME_STEP and "SAME_STEP" not in inspect.getsource(
            RecordEpisodeStatistics.step):
        pytest.skip(f"gymnasium {gym.__version__}'s RecordEpisodeStatistics counts SAME_STEP "
                    f"episodes as NEXT_STEP ones (one step short)")
    env = make_gym_vec_env("crowd", 2, max_steps=6, autoreset_mode=mode)
    w = DictInfoToList(RecordEpisodeStatistics(env, stats_key="gym_episode"))
    w.reset(seed=0)
    seen = 0
    for a in actions_for(env, 16):
        _, _, term, trunc, infos = w.step(a)
        for k, info in enumerate(infos):
            if "gym_episode" in info:
                seen += 1
                assert info["episode"]["l"] == info["gym_episode"]["l"]
                assert info["episode"]["r"] == pytest.approx(info["gym_episode"]["r"], rel=1e-12)
                assert ("metrics" in info) == (k % env.n_agents == 0)
    assert seen >= 2 * env.num_envs


@pytest.mark.parametrize("bad, match", [
    (dict(num_envs=0), "num_envs"), (dict(seed=-1), "seed"),
    (dict(autoreset_mode="Disabled"), "autoreset_mode"),
    (dict(constraints=[0, 1, 2, 1, 0], scenario="nonholonomic"), "parameter sharing.*body_0")])
def test_bad_construction_arguments_raise_naming_the_field(bad, match):
    kw = {"scenario": "sync", "num_envs": 2, **bad}
    with pytest.raises(ValueError, match=match):
        make_gym_vec_env(kw.pop("scenario"), kw.pop("num_envs"), **kw)


def test_bad_reset_and_step_arguments_raise_and_change_nothing():
    env = make_gym_vec_env("sync", 2)
    with pytest.raises(ValueError, match="call reset"):
        env.step(np.zeros((8, 6)))
    env.reset(seed=0)
    p0 = env.sim.p.copy()
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=-3)
    with pytest.raises(ValueError, match="reset options"):  # not rotations
        env.reset(options={"rotations": np.zeros((4, 3, 3))})
    with pytest.raises(ValueError, match="options must be a dict"):
        env.reset(options=[{"positions": p0[0]}])
    with pytest.raises(ValueError, match="a list of seeds is not supported"):
        env.reset(seed=[1, 2])
    bad = np.zeros((8, 6))
    bad[5, 1] = np.inf
    with pytest.raises(ValueError, match=r"slot 5 \(env 1, body_1\)"):
        env.step(bad)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((8, 5)))
    assert np.array_equal(env.sim.p, p0)


def test_render_gives_one_frame_per_simulated_env():
    pytest.importorskip("matplotlib")
    env = make_gym_vec_env("formation_obstacles", 2, render_mode="rgb_array")
    env.reset(seed=0)
    frames = env.render()
    assert len(frames) == 2 and frames[0].ndim == 3 and frames[0].shape[2] == 3
    env.close()


def test_reset_options_give_every_env_that_start():
    E, seed = 2, 5
    env = make_gym_vec_env("formation_obstacles", E, seed=seed)
    n = env.n_agents
    ref = rigid_body_sync_v0.parallel_env("formation_obstacles")
    ref.reset(seed=999)
    P = ref.unwrapped._sim.p[0].copy()
    obs, _ = env.reset(seed=seed, options={"positions": P})
    for e in range(E):
        r, _ = ref.reset(seed=seed + e, options={"positions": P})
        np.testing.assert_array_equal(obs[e * n:(e + 1) * n],
                                      np.stack([r[a] for a in ref.possible_agents]))


def test_call_get_attr_and_set_attr_act_on_the_shared_batched_env():
    env = make_gym_vec_env("sync", 2)
    N = env.num_envs
    assert env.get_attr("n_agents") == (4,) * N
    assert env.call("n_agents") == (4,) * N
    env.reset(seed=0)
    f = (lambda obs, a: a)
    env.set_attr("action_filter", f)
    assert env.action_filter is f
    env.set_attr("action_filter", [None] * N)
    assert env.action_filter is None
    with pytest.raises(ValueError, match="every slot shares one batched env"):
        env.set_attr("action_filter", [f] + [None] * (N - 1))
    with pytest.raises(AttributeError, match="fixed when the vec env is built"):
        env.set_attr("n_agents", 3)
    with pytest.raises(TypeError, match="action_filter must be a callable"):
        env.set_attr("action_filter", 3)


def test_episode_t_is_the_episodes_own_seconds_as_record_episode_statistics():
    import time

    env = make_gym_vec_env("sync", 1, max_steps=3, autoreset_mode=AutoresetMode.SAME_STEP)
    time.sleep(0.3)  # the env's age is not the episode's time
    env.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(3):
        *_, infos = env.step(np.zeros((env.num_envs, env.action_size)))
    took = time.perf_counter() - t0
    assert infos["_episode"].all()
    assert (infos["episode"]["t"] <= took + 1e-6).all()


def test_next_step_ignores_the_actions_of_slots_that_restart_and_checks_the_others():
    env = make_gym_vec_env("sync", 2, max_steps=2)
    n = env.n_agents
    env.reset(seed=0)
    zero = np.zeros((env.num_envs, env.action_size))
    env.step(zero)
    *_, trunc, _ = env.step(zero)
    assert trunc.all()
    bad = zero.copy()
    bad[1, 0] = bad[n, 3] = np.nan  # both envs restart on this step: their actions are not used
    obs, rew, *_ = env.step(bad)
    assert np.isfinite(obs).all() and (rew == 0).all()
    bad = zero.copy()
    bad[n, 0] = np.inf  # both step now
    with pytest.raises(ValueError, match=rf"slot {n} \(env 1, body_0\)"):
        env.step(bad)


def test_np_random_follows_the_reset_seed_and_threads_default_to_one():
    env = make_gym_vec_env("sync", 2)
    assert env.sim.threads == 1
    env.reset(seed=5)
    assert env.np_random_seed == 5
    a = env.np_random.random()
    env.reset(seed=5)
    assert env.np_random.random() == a


def test_next_step_a_reset_after_an_episode_end_forgets_the_pending_restart():
    """NEXT_STEP: an env that ended waits to restart at the next step, but reset(seed=s) starts
    every env anew: the step after it is a fresh env's step after reset(seed=s) (the actions
    are used, the rewards are not zeroed, nothing is restarted again)."""
    kw = dict(seed=1, max_steps=2)
    env = make_gym_vec_env("sync", 2, **kw)
    env.reset(seed=0)
    zero = np.zeros((env.num_envs, env.action_size))
    env.step(zero)
    *_, trunc, _ = env.step(zero)
    assert trunc.all()  # both envs wait for their restart
    a = actions_for(env, 1, seed=4)[0]
    env.reset(seed=7)
    got = env.step(a)
    fresh = make_gym_vec_env("sync", 2, **kw)
    fresh.reset(seed=7)
    want = fresh.step(a)
    assert data_equivalence(got[:4], want[:4], exact=True)
    assert (got[1] != 0).all()
