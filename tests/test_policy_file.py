"""A policy file is checked whole when it is loaded (training/policy.py): a damaged one raises
one ValueError naming the file, the entry and what it must be, before anything acts."""
import json
import os
import re

import numpy as np
import pytest

from envs import rigid_body_sync_v0
from training import load_policy
from training.policy import META_KEYS, PolicyFileError, read_policy_file
from training.shipped import POLICY_DIR, shipped_policies

SYNC = os.path.join(POLICY_DIR, "sync", "policy.npz")


@pytest.fixture(scope="module")
def arrays():
    with np.load(SYNC, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


@pytest.fixture(scope="module")
def env():
    return rigid_body_sync_v0.parallel_env("sync")


def with_meta(arrays, **change):
    meta = json.loads(str(arrays["meta"]))
    meta.update(change)
    for key in [k for k, v in change.items() if v is KeyError]:
        del meta[key]
    return np.str_(json.dumps(meta))


def nan_at(x, index):
    x = x.copy()
    x[index] = np.nan
    return x


# each: what to change (None drops the array), the message it must give
DAMAGE = {
    "w0 three columns short": (lambda a: {"w0": a["w0"][:, :-3]},
                               r"w0 must have 46 columns \(the obs size of meta\['layout'\]\)"),
    "w1 missing rows": (lambda a: {"w1": a["w1"][:-5]}, r"w1 must have 64 rows"),
    "b0 one short": (lambda a: {"b0": a["b0"][:-1]}, r"b0 must have shape \(64,\)"),
    "w0 3-D": (lambda a: {"w0": a["w0"][..., None]}, r"w0 must be a 2-D matrix"),
    "obs_mean of length 5": (lambda a: {"obs_mean": a["obs_mean"][:5]},
                             r"obs_mean must have shape \(46,\)"),
    "a NaN weight": (lambda a: {"w1": nan_at(a["w1"], (3, 7))},
                     r"w1 must be finite, got nan at index \(3, 7\)"),
    "obs_var < 0": (lambda a: {"obs_var": a["obs_var"] - 1.0}, r"obs_var must be >= 0"),
    "clip_obs NaN": (lambda a: {"clip_obs": np.float64(np.nan)},
                     r"clip_obs must be a finite number > 0"),
    "clip_obs 0": (lambda a: {"clip_obs": np.float64(0.0)}, r"clip_obs must be"),
    "epsilon < 0": (lambda a: {"epsilon": np.float64(-1e-8)}, r"epsilon must be >= 0"),
    "no variance to divide by": (lambda a: {"obs_var": np.zeros(46), "epsilon": np.float64(0)},
                                 r"obs_var \+ epsilon must be > 0"),
    "unknown activation": (lambda a: {"activation": np.str_("gelu")},
                           r"activation must be one of \['relu', 'tanh'\]"),
    "meta not JSON": (lambda a: {"meta": np.str_("{not json")}, r"meta must be a JSON object"),
    "meta a list": (lambda a: {"meta": np.str_("[1, 2]")}, r"meta must be a JSON object"),
    "b1 missing": (lambda a: {"b1": None}, r"the archive must hold array 'b1'"),
    "obs_var missing": (lambda a: {"obs_var": None}, r"the archive must hold array 'obs_var'"),
    "a layer past a gap": (lambda a: {"b3": a["b2"]}, r"array 'b3' must continue the layer"),
    "meta without layout": (lambda a: {"meta": with_meta(a, layout=KeyError)},
                            r"meta must have key 'layout'"),
    "meta layout broken": (lambda a: {"meta": with_meta(a, layout={"nearby": 3})},
                           r"meta\['layout'\] must be an observation layout"),
    "meta obs_size off": (lambda a: {"meta": with_meta(a, obs_size=40)},
                          r"meta\['obs_size'\] must be 46"),
    "meta action_size off": (lambda a: {"meta": with_meta(a, action_size=5)},
                             r"w2 must have 5 rows \(meta\['action_size'\]\)"),
    "unknown residual": (lambda a: {"meta": with_meta(a, residual="nobody")},
                         r"meta\['residual'\] must be null or a scripted policy"),
    "residual_scale NaN": (lambda a: {"meta": with_meta(a, residual_scale=float("nan"))},
                           r"meta\['residual_scale'\] must be a finite number >= 0"),
}


@pytest.mark.parametrize("case", list(DAMAGE))
def test_a_damaged_policy_file_is_refused_at_load_naming_the_file_and_entry(case, arrays, env,
                                                                         tmp_path):
    change, message = DAMAGE[case]
    damaged = dict(arrays)
    for key, value in change(arrays).items():
        if value is None:
            del damaged[key]
        else:
            damaged[key] = value
    path = str(tmp_path / "policy.npz")
    np.savez(path, **damaged)
    with pytest.raises(PolicyFileError, match=rf"^policy file {re.escape(path)}: {message}"):
        load_policy(path, env)
    with pytest.raises(ValueError, match=message):  # read_policy_file alone checks as much
        read_policy_file(path, required=META_KEYS)


@pytest.mark.parametrize("kind", ["npy", "text", "empty", "truncated zip"])
def test_a_file_that_is_not_an_npz_archive_is_refused_naming_it(kind, arrays, env, tmp_path):
    path = str(tmp_path / "policy.npz")
    if kind == "npy":
        with open(path, "wb") as f:
            np.save(f, arrays["w0"])
    elif kind == "text":
        with open(path, "w") as f:
            f.write("w0 = [[1, 2], [3, 4]]\n")
    elif kind == "empty":
        open(path, "wb").close()
    else:
        with open(SYNC, "rb") as f:
            head = f.read(300)
        with open(path, "wb") as f:
            f.write(head)
    got = {"npy": r"an \.npy file", "text": r"a file starting b'w0 = \['",
           "empty": "a file starting b''", "truncated zip": "BadZipFile"}[kind]
    with pytest.raises(PolicyFileError, match=rf"^policy file {re.escape(path)}: the file "
                                              rf"must be an \.npz archive .*, got {got}"):
        load_policy(path, env)


def test_every_shipped_policy_file_passes_the_checks():
    shipped = shipped_policies()
    assert "sync" in shipped
    for name, (_, _, folder, _) in shipped.items():
        mlp, meta = read_policy_file(os.path.join(folder, "policy.npz"), required=META_KEYS)
        assert mlp.obs_size == meta["obs_size"] and mlp.action_size == meta["action_size"], name


def test_a_file_without_normalization_loads_and_acts_finitely(arrays, env, tmp_path):
    """export's no-normalization form: ``norm_obs`` off, ``clip_obs`` inf, ``epsilon`` 0."""
    plain = dict(arrays, norm_obs=np.bool_(False), clip_obs=np.float64(np.inf),
                 epsilon=np.float64(0.0), obs_mean=np.zeros(46), obs_var=np.ones(46))
    path = str(tmp_path / "policy.npz")
    np.savez(path, **plain)
    policy = load_policy(path, env)
    obs, _ = env.reset(seed=0)
    actions = policy.act(obs)
    assert all(np.isfinite(a).all() for a in actions.values())


def test_a_missing_path_is_still_file_not_found(env, tmp_path):
    with pytest.raises(FileNotFoundError, match="no policy file"):
        load_policy(str(tmp_path), env)  # a folder without policy.npz
    with pytest.raises(FileNotFoundError, match="no policy file"):
        load_policy(str(tmp_path / "nothing.npz"), env)


@pytest.mark.parametrize("activation", ["tanh", "relu"])
def test_the_mlp_sums_in_input_order_whatever_blas_the_cpu_picks(activation):
    """Each output is ``((x_0 w_0 + x_1 w_1) + ...) + b`` in IEEE double, then the activation
    (libm's tanh): a pure-Python evaluation in that order gives the same bits. numpy's ``@``
    went through BLAS, whose kernel (chosen by CPU) rounds the sums otherwise."""
    import math

    from training.policy import MLP

    rng = np.random.default_rng(3)
    sizes = (23, 16, 16, 6)
    data = {"activation": np.array(activation), "norm_obs": np.array(True),
            "obs_mean": rng.normal(size=23), "obs_var": rng.uniform(0.1, 2, 23),
            "epsilon": np.array(1e-8), "clip_obs": np.array(10.0)}
    for k in range(3):
        data[f"w{k}"] = rng.normal(size=(sizes[k + 1], sizes[k])) / 3
        data[f"b{k}"] = rng.normal(size=sizes[k + 1]) / 3
    mlp = MLP(data)
    obs = rng.normal(size=(2, 3, 23)) * 3
    got = mlp(obs)
    act = math.tanh if activation == "tanh" else (lambda y: y if y > 0.0 else 0.0)
    for idx in np.ndindex(obs.shape[:-1]):
        x = [float(v) for v in mlp.normalize(obs[idx])]
        for k in range(3):
            W, b = data[f"w{k}"], data[f"b{k}"]
            y = []
            for j in range(W.shape[0]):
                acc = 0.0
                for i in range(W.shape[1]):
                    acc += x[i] * float(W[j, i])
                y.append(acc + float(b[j]))
            x = [act(v) for v in y] if k < 2 else [min(1.0, max(-1.0, v)) for v in y]
        assert got[idx].tolist() == x


def _sb3_actor(arrays):
    """SB3's own actor (an ``ActorCriticPolicy``, [64, 64] tanh as training builds it) holding
    the file's layers, and a ``VecNormalize`` holding its observation statistics."""
    import gymnasium as gym
    import torch
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    D, A = arrays["w0"].shape[1], arrays["w2"].shape[0]
    obs_space = gym.spaces.Box(-np.inf, np.inf, (D,), np.float32)
    act_space = gym.spaces.Box(-1.0, 1.0, (A,), np.float32)

    class Blank(gym.Env):
        observation_space, action_space = obs_space, act_space

    norm = VecNormalize(DummyVecEnv([Blank]), training=False, norm_obs=True, norm_reward=False,
                        clip_obs=float(arrays["clip_obs"]), epsilon=float(arrays["epsilon"]))
    norm.obs_rms.mean = arrays["obs_mean"].copy()
    norm.obs_rms.var = arrays["obs_var"].copy()
    policy = ActorCriticPolicy(obs_space, act_space, lambda _: 3e-4, net_arch=[64, 64],
                               activation_fn=torch.nn.Tanh)
    linears = [m for m in policy.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        for k, layer in enumerate(linears + [policy.action_net]):
            layer.weight.copy_(torch.from_numpy(arrays[f"w{k}"]))
            layer.bias.copy_(torch.from_numpy(arrays[f"b{k}"]))
    return norm, policy


def test_observations_far_outside_the_statistics_are_clipped_as_vecnormalize_clips_them(arrays,
                                                                                      env):
    """The numpy policy's observation map is VecNormalize's, clip included: observations tens of
    ``clip_obs`` standard deviations from the mean (a body far off, a huge relative velocity) act
    as if at ``+-clip_obs`` sigma, as SB3's VecNormalize + torch actor act on them. Checked two
    ways: against SB3 itself (float32 in torch: 1e-5, the training test's 1e-6 with headroom for
    the inputs at 10 sigma), and bit for bit against the file's layers run on the input
    normalized and clipped by hand (float64, the same sums). The unclipped inputs give actions
    > 0.05 away, so a policy without the clip fails both."""
    torch = pytest.importorskip("torch")
    pytest.importorskip("stable_baselines3")

    from training.policy import MLP

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        norm, policy = _sb3_actor(arrays)
        mlp, _ = read_policy_file(SYNC, required=META_KEYS)
        obs, _ = env.reset(seed=0)
        base = np.stack([np.asarray(o, dtype=np.float64) for o in obs.values()])
        rng = np.random.default_rng(0)
        mean, std = arrays["obs_mean"], np.sqrt(arrays["obs_var"] + arrays["epsilon"])
        clip = float(arrays["clip_obs"])
        far = np.tile(base, (8, 1))
        out = rng.random(far.shape) < 0.3  # ~14 of 46 entries a row, at 2 to 60 clips out
        sign = rng.choice([-1.0, 1.0], far.shape)
        far[out] = (mean + sign * rng.uniform(2.0, 60.0, far.shape) * clip * std)[out]
        got = mlp(far)
        assert got.shape == (len(far), arrays["w2"].shape[0])
        sb3, _ = policy.predict(norm.normalize_obs(far), deterministic=True)
        np.testing.assert_allclose(got, sb3, rtol=0, atol=1e-5)
        plain = MLP(dict(arrays, norm_obs=np.bool_(False)))
        clipped = np.clip((far - mean) / std, -clip, clip)
        assert np.array_equal(got, plain(clipped))
        unclipped = plain((far - mean) / std)
        assert np.abs(unclipped - sb3).max(axis=1).min() > 0.05  # every row tells them apart
    finally:
        torch.set_num_threads(threads)
