"""RLlib training and Ray-parallel evaluation (the rllib extra): the tests that need Ray carry the
``rllib`` marker and skip without it; ``.ci/run`` runs them in a venv with the extra."""
import numpy as np
import pytest

from training.config import load_config
from training.gym_vec import make_gym_vec_env
from training.rllib_train import RunnerSeeds, translate


@pytest.fixture(scope="module")
def ray_local():
    ray = pytest.importorskip("ray")
    pytest.importorskip("ray.rllib")
    started = not ray.is_initialized()
    if started:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    if started:
        ray.shutdown()


def tiny(tmp_path=None, **top):
    return load_config(None, sets=["ppo.n_steps=32", "ppo.batch_size=512", "ppo.n_epochs=1",
                                   "eval_seeds=2", "checkpoint_every=1024"],
                       timesteps=2048, num_envs=4, **top)


def test_runner_seeds_keep_each_runners_env_streams_apart():
    """RLlib resets runner w with seed + w; runner w's env e must start from seed + (w-1) E + e."""
    base, E = 100, 3
    starts = {}
    for w in (1, 2):
        env = RunnerSeeds(make_gym_vec_env("sync", E, seed=base), base)
        obs, _ = env.reset(seed=base + w)
        for e in range(E):
            ref, _ = make_gym_vec_env("sync", 1, seed=base + (w - 1) * E + e).reset()
            assert np.array_equal(obs[e * 4:(e + 1) * 4], ref)
            starts[(w, e)] = obs[e * 4:(e + 1) * 4]
    assert not np.array_equal(starts[(1, 1)], starts[(2, 0)])


def test_settings_without_an_rllib_counterpart_are_refused_naming_them():
    with pytest.raises(ValueError, match="ppo.target_kl"):
        translate(load_config(None, sets=["ppo.target_kl=0.02"]), 1, 4)
    with pytest.raises(ValueError, match=r"num_envs \(32\) must be a multiple of --env-runners"):
        translate(load_config(None), 3, 4)
    tr = translate(load_config(None, sets=["ppo.learning_rate='linear:1e-3'"]), 2, 4)
    assert tr["training"]["lr"] == [[0, 1e-3], [20_000_000, 0.0]]
    assert tr["env_runners"]["num_envs_per_env_runner"] == 16 * 4
    assert tr["training"]["train_batch_size_per_learner"] == 128 * 32 * 4
    assert any("norm_reward" in s for s in tr["not_translated"])


@pytest.mark.rllib
def test_evaluation_on_two_ray_workers_equals_the_serial_run_bit_for_bit(ray_local, tmp_path):
    from baselines.evaluate import evaluate, main

    seeds = range(3, 7)
    serial = evaluate("formation_obstacles", "avoidance", seeds, overrides={"max_steps": 80})
    par = evaluate("formation_obstacles", "avoidance", seeds, overrides={"max_steps": 80},
                   workers=2, out=str(tmp_path / "par"))
    assert par.to_json() == serial.to_json() and par.seeds == list(seeds)
    for a, b in zip(serial.series, par.series):
        for key in ("e_p", "e_R", "potential"):
            assert np.array_equal(getattr(a, key), getattr(b, key))
    assert np.array_equal(serial.series[0].positions, par.series[0].positions)
    assert par.series[1].positions is None  # keep_poses=1, as serial
    # every row went to episodes.csv as its episode finished (in any order), equal to serial's
    logged = (tmp_path / "par" / "episodes.csv").read_text().splitlines()
    assert sorted(logged[1:]) == sorted(serial.to_csv().splitlines()[1:])
    # the CLI spreads seeds the same way
    out = tmp_path / "cli"
    assert main(["--scenario", "sync", "--policy", "passivity", "--episodes", "3", "--workers",
                 "2", "--out", str(out), "--quiet", "--no-plots"]) == 0
    assert (out / "summary.json").read_text() == evaluate(
        "sync", "passivity", range(3)).to_json() + "\n"


@pytest.mark.rllib
def test_rllib_trains_and_its_checkpoint_runs_in_the_harness(ray_local, tmp_path, monkeypatch):
    from baselines.evaluate import evaluate
    from training import load_policy
    from training.train import main

    monkeypatch.chdir(tmp_path)  # a relative --out, as the docs' (RLlib takes only absolute)
    out = tmp_path / "run"
    assert main(["--backend", "rllib", "--scenario", "sync", "--out", "run", "--timesteps",
                 "2048", "--num-envs", "4", "--set", "ppo.n_steps=32", "--set",
                 "ppo.batch_size=512", "--set", "ppo.n_epochs=1", "--set", "eval_seeds=2",
                 "--set", "checkpoint_every=1024", "--no-progress"]) == 0
    for name in ("config.yaml", "curve.csv", "policy.npz", "train_info.json", "eval.json"):
        assert (out / name).exists(), name
    rows = (out / "curve.csv").read_text().splitlines()
    assert len(rows) == 1 + 4  # header, then one row per iteration of 512 agent-steps
    ckpts = sorted(p.name for p in (out / "checkpoints").iterdir())
    assert ckpts == ["final", "ts_1024", "ts_2048"]
    for path in (out, out / "checkpoints" / "ts_1024"):
        res = evaluate("sync", lambda env, p=str(path): load_policy(p, env), range(2),
                       overrides={"reward_mode": "log_progress", "effort_weight": 0.05})
        assert res.summary["episodes"] == 2


@pytest.mark.rllib
def test_exported_policy_is_the_rllib_modules_deterministic_action(ray_local, tmp_path):
    import torch
    from ray.rllib.connectors.env_to_module import MeanStdFilter

    from training.policy import read_policy_file
    from training.rllib_train import build_algo_config, export_rllib_policy

    cfg = tiny(scenario="formation_obstacles")
    cfg["overrides"] = {}
    algo_cfg, _ = build_algo_config(cfg, 1)
    algo = algo_cfg.build_algo()
    try:
        algo.train()
        env = make_gym_vec_env("formation_obstacles", 2, seed=7)
        meta = {"action_size": env.action_size}
        path = export_rllib_policy(algo, meta, str(tmp_path / "policy.npz"), "tanh")
        mlp, _ = read_policy_file(path)
        obs, _ = env.reset()
        for _ in range(5):
            obs = env.step(env.action_space.sample())[0]
        (flt,) = [c for c in algo.env_runner._env_to_module.connectors
                  if isinstance(c, MeanStdFilter)]
        (rllib_filter,) = flt._filters.values()
        assert mlp.norm_obs and rllib_filter.running_stats.num_pushes > 0
        normed = rllib_filter(obs, update=False)
        with torch.no_grad():
            out = algo.get_module().forward_inference({"obs": torch.from_numpy(normed)})
        theirs = np.clip(out["action_dist_inputs"].numpy()[:, :env.action_size], -1, 1)
        np.testing.assert_allclose(mlp(obs), theirs, atol=2e-5)
    finally:
        algo.stop()
