"""Training end to end on a few thousand agent-steps: configs, the CLI and its output folder,
export (numpy == torch), load_policy in the harness, residual and filtered training, compare."""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numba
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from training import config as tc  # noqa: E402
from training.train import main as train_main  # noqa: E402

TINY = ["--num-envs", "2", "--set", "ppo.n_steps=64", "--set", "ppo.batch_size=128",
        "--set", "ppo.n_epochs=2", "--set", "checkpoint_every=512", "--set", "eval_seeds=2",
        "--no-progress"]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("runs") / "sync")
    rc = train_main(["--scenario", "sync", "--out", out, "--timesteps", "1024",
                     "--override", "max_steps=40"] + TINY)
    assert rc == 0
    return out


# ---------------------------------------------------------------------- configs
def test_config_defaults_files_and_dotted_settings():
    cfg = tc.load_config(tc.config_path("sync"), sets=["ppo.learning_rate=1e-4"],
                         overrides={"max_steps": 50}, num_envs=4)
    assert cfg["name"] == "sync" and cfg["scenario"] == "sync"
    assert cfg["ppo"]["learning_rate"] == 1e-4 and cfg["ppo"]["n_steps"] == 128
    assert cfg["overrides"]["reward_mode"] == "log_progress"
    assert cfg["overrides"]["max_steps"] == 50  # merged into the file's overrides
    assert cfg["num_envs"] == 4 and cfg["torch_threads"] == 1 and cfg["env_threads"] == 1


def test_dotted_settings_given_again_take_the_last_value_dicts_included():
    """A key given twice takes its last value, a dict literal too (a diff review found the
    second dict refused as if its keys had been given one by one)."""
    obst = ['obstacles={"centres": [1, 2, 3], "radii": 1}', 'obstacles={"centres": [0, 0, 9], '
            '"radii": 2}']
    assert tc.dotted(obst, "--override") == {"obstacles": {"centres": [0, 0, 9], "radii": 2}}
    assert tc.dotted(["ppo.gamma=0.9", "ppo.gamma=0.8", "ppo.n_steps=3"]) == \
        {"ppo": {"gamma": 0.8, "n_steps": 3}}
    with pytest.raises(ValueError, match="--set a.b: a is given a value of its own"):
        tc.dotted(['a={"b": 1}', "a.b=2"])


@pytest.mark.parametrize("sets, match", [
    (["ppo.learnig_rate=1e-4"], "did you mean 'ppo.learning_rate'"),
    (["timestep=5"], "timesteps"),
    (["num_envs=0"], "num_envs"),
    (["eval_seeds=2000000"], "below the training seed"),
    (["policy.activation=gelu"], "activation"),
    (["max_minutes=-1"], "max_minutes"),
])
def test_bad_training_settings_name_the_key(sets, match):
    with pytest.raises((KeyError, ValueError), match=match):
        tc.load_config(tc.config_path("sync"), sets=sets)


_SYNC = ["--scenario", "sync"]
_M1 = ["--scenario", "nonholonomic_m1"]
_THREADS = numba.config.NUMBA_NUM_THREADS


@pytest.mark.parametrize("argv, key, expect", [
    (_SYNC + ["--set", f"env_threads={_THREADS + 1}"], "env_threads", f"in [1, {_THREADS}]"),
    (_SYNC + ["--seed", str(2**32)], "seed", "in [0, 4294967295]"),
    (_SYNC + ["--residual", "nosuchpolicy"], "residual", "'avoidance'"),
    (_SYNC + ["--set", "residual_scale=abc"], "residual_scale", "> 0"),
    (_SYNC + ["--set", "residual_scale=0"], "residual_scale", "> 0"),
    (_M1 + ["--residual", "avoidance"], "residual 'avoidance' does not fit", "holonomic"),
    (_M1 + ["--set", "baseline=avoidance"], "baseline 'avoidance' does not fit", "holonomic"),
    (["--scenario", "formation_obstacles", "--override", "n_nearby=0", "--set", "baseline=None"],
     "safety_filter True does not fit", "no 'nearby' slots"),
    (_SYNC + ["--set", "baseline=nosuch"], "baseline", "'passivity'"),
    (_SYNC + ["--set", "ppo.learning_rate=1e400"], "ppo.learning_rate", "finite number > 0"),
    (_SYNC + ["--set", "ppo.learning_rate=linear:1e400"], "ppo.learning_rate", "linear:"),
    (_SYNC + ["--set", "ppo.n_steps=0"], "ppo.n_steps", "an integer in [1, 16777216]"),
    (_SYNC + ["--set", "ppo.batch_size=abc"], "ppo.batch_size", ">= 2"),
    (_SYNC + ["--set", "ppo.batch_size=1"], "ppo.batch_size", ">= 2"),
    (_SYNC + ["--set", "ppo.n_epochs=0"], "ppo.n_epochs", ">= 1"),
    (_SYNC + ["--set", "ppo.gamma=5"], "ppo.gamma", "in [0, 1]"),
    (_SYNC + ["--set", "ppo.gae_lambda=-0.5"], "ppo.gae_lambda", "in [0, 1]"),
    (_SYNC + ["--set", "ppo.clip_range=0"], "ppo.clip_range", "> 0"),
    (_SYNC + ["--set", "ppo.ent_coef=-0.01"], "ppo.ent_coef", ">= 0"),
    (_SYNC + ["--set", "ppo.vf_coef=abc"], "ppo.vf_coef", ">= 0"),
    (_SYNC + ["--set", "ppo.max_grad_norm=0"], "ppo.max_grad_norm", "> 0"),
    (_SYNC + ["--set", "ppo.target_kl=-1"], "ppo.target_kl", "> 0 or null"),
    (_SYNC + ["--set", "vec_normalize.clip_obs=-1"], "vec_normalize.clip_obs", "> 0"),
    (_SYNC + ["--set", "vec_normalize.clip_reward=0"], "vec_normalize.clip_reward", "> 0"),
    (_SYNC + ["--set", "vec_normalize.norm_obs=1"], "vec_normalize.norm_obs", "true or false"),
    (_SYNC + ["--set", "policy.log_std_init=abc"], "policy.log_std_init", "finite number"),
    (_SYNC + ["--set", "policy.log_std_init=1e400"], "policy.log_std_init", "finite number"),
    (_SYNC + ["--set", "policy.net_arch=[]"], "policy.net_arch", "non-empty list"),
    (_SYNC + ["--num-envs", "70000"], "num_envs", "in [1, 65536]"),
])
def test_bad_settings_exit_2_naming_the_key_before_any_output(argv, key, expect, tmp_path,
                                                              capsys):
    out = tmp_path / "run"
    rc = train_main(["--out", str(out), "--timesteps", "64"] + TINY + argv)
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error: training config") and err.count("\n") == 1, err
    assert key in err and expect in err, err
    assert not out.exists()


@pytest.mark.parametrize("argv, expect", [
    # TINY sets ppo's keys first
    (["--set", "ppo=1", "--set", "ppo.gamma=0.9"], "--set ppo: its keys are given too"),
    (["--set", "policy.log_std_init=0", "--set", "policy.log_std_init.x=1"],
     "--set policy.log_std_init.x: policy.log_std_init is given a value of its own"),
    (["--override", "dt=0.1", "--override", "dt.x=2"], "--override dt.x: dt is given a value"),
    (["--set", "ppo.gamma=" + "-" * 60000 + "1"], "ppo.gamma must be a finite number"),
])
def test_clashing_or_unparsable_settings_exit_2_on_one_short_line(argv, expect, tmp_path,
                                                                  capsys):
    """A key given a value and keys of its own, and a value too deeply nested for Python's
    parser (a MemoryError in ast.literal_eval), end in one line, not a traceback."""
    out = tmp_path / "run"
    rc = train_main(["--out", str(out), "--timesteps", "64"] + TINY + _SYNC + argv)
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error: ") and err.count("\n") == 1, err[:300]
    assert expect in err and len(err) < 400, err[:300]
    assert not out.exists()


def test_every_config_key_has_a_rule():
    def keys(d, where=""):
        for k, v in d.items():
            if isinstance(v, dict) and k != "overrides":
                yield from keys(v, f"{where}{k}.")
            elif k != "overrides":
                yield where + k

    assert sorted(keys(tc.DEFAULTS)) == sorted(tc.RULES)


def test_settings_at_the_ends_of_their_ranges_are_accepted():
    cfg = tc.load_config(None, seed=2**32 - 1, sets=[
        "ppo.gamma=1", "ppo.gae_lambda=0", "ppo.ent_coef=0", "ppo.vf_coef=0", "ppo.n_steps=1",
        "ppo.batch_size=2", "ppo.target_kl=None", "policy.log_std_init=-3", "max_minutes=None",
        "ppo.learning_rate=linear:1e-3", "residual=avoidance", "residual_scale=2",
        "checkpoint_every=0", "eval_seeds=0"])
    assert cfg["seed"] == 2**32 - 1 and cfg["ppo"]["gamma"] == 1


def test_every_shipped_config_passes_the_checks_made_before_output():
    from training.train import check_env_config

    folder = os.path.dirname(tc.config_path("sync"))
    for name in sorted(f[:-5] for f in os.listdir(folder) if f.endswith(".yaml")):
        check_env_config(tc.load_config(tc.config_path(name)))


@pytest.mark.parametrize("contents, words", [
    (None, ["cannot be read", "directory"]),
    ("ppo: {n_steps: 16\n", ["not valid YAML", "line 2", "from line 1"]),
    (b"\xff\xfe\x00", ["cannot be read"]),
    ("", ["is empty"]),  # not the defaults' 20M-step run
])
def test_an_unreadable_or_malformed_config_file_exits_2_naming_it(contents, words, tmp_path,
                                                                  capsys):
    path = tmp_path / "cfg.yaml"
    if contents is None:
        path.mkdir()
    elif isinstance(contents, bytes):
        path.write_bytes(contents)
    else:
        path.write_text(contents)
    out = tmp_path / "run"
    assert train_main(["--config", str(path), "--out", str(out)] + TINY) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: training config {str(path)!r}") and err.count("\n") == 1
    for w in words:
        assert w in err, (w, err)
    assert not out.exists()


def test_config_names_cannot_leave_the_config_folder():
    with pytest.raises(ValueError, match="letters"):
        tc.config_path("../../etc/passwd")
    with pytest.raises(KeyError, match="shipped configs"):
        tc.config_path("no_such_config")


# ---------------------------------------------------------------------- the run
def test_a_tiny_run_writes_everything_and_its_curve(tiny_run):
    for f in ("config.yaml", "curve.csv", "model.zip", "vecnormalize.pkl", "policy.npz",
              "train_info.json", "eval.json", "tb", "checkpoints"):
        assert os.path.exists(os.path.join(tiny_run, f)), f
    info = json.load(open(os.path.join(tiny_run, "train_info.json")))
    assert info["timesteps"] >= 1024 and info["torch_threads"] == 1
    assert info["segments"][0]["command"].startswith("python -m training.train")
    rows = open(os.path.join(tiny_run, "curve.csv")).read().splitlines()
    assert rows[0].startswith("timesteps,wall_s,episodes,success_rate")
    assert len(rows) >= 3  # a row per rollout
    saved = tc.load_config(os.path.join(tiny_run, "config.yaml"))
    assert saved["overrides"]["max_steps"] == 40 and saved["num_envs"] == 2


def test_numpy_policy_equals_the_torch_forward(tiny_run):
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from training import make_vec_env
    from training.policy import read_policy_file

    mlp, meta = read_policy_file(os.path.join(tiny_run, "policy.npz"))
    venv = make_vec_env("sync", 3, seed=9, **meta["overrides"])
    norm = VecNormalize.load(os.path.join(tiny_run, "vecnormalize.pkl"), venv)
    norm.training = False
    model = PPO.load(os.path.join(tiny_run, "model.zip"), device="cpu")
    obs = venv.reset()
    rng = np.random.default_rng(0)
    for _ in range(25):
        torch_act, _ = model.predict(norm.normalize_obs(obs), deterministic=True)
        np.testing.assert_allclose(mlp(obs), torch_act, rtol=0, atol=1e-6)
        obs, *_ = venv.step(rng.uniform(-1, 1, (venv.num_envs, venv.action_size)))


def test_the_learned_policy_runs_in_the_harness_and_is_deterministic(tiny_run):
    from baselines.evaluate import evaluate
    from training import load_policy

    def run():
        return evaluate("sync", lambda env: load_policy(tiny_run, env), [3, 4],
                        overrides={"reward_mode": "log_progress", "max_steps": 40},
                        record=False)

    a, b = run(), run()
    assert a.rows == b.rows and a.summary["episodes"] == 2
    assert a.policy == "learned"


def test_load_policy_refuses_an_env_of_another_layout(tiny_run):
    from envs import rigid_body_sync_v0
    from training import load_policy

    env = rigid_body_sync_v0.parallel_env("sync", n_nearby=1)
    with pytest.raises(ValueError, match="n_nearby"):
        load_policy(tiny_run, env)
    with pytest.raises(FileNotFoundError):
        load_policy(os.path.join(tiny_run, "nothing"), env)


def test_out_folder_is_checked_first_and_resume_continues(tiny_run, tmp_path, capsys):
    # a non-empty --out is refused before anything runs
    rc = train_main(["--scenario", "sync", "--out", tiny_run, "--timesteps", "512"] + TINY)
    assert rc == 2 and "not empty" in capsys.readouterr().err
    f = tmp_path / "afile"
    f.write_text("x")
    assert train_main(["--scenario", "sync", "--out", str(f), "--timesteps", "512"] + TINY) == 2
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    rc = train_main(["--scenario", "sync", "--out", str(tmp_path / "other"), "--timesteps",
                     "512", "--overwrite"] + TINY)
    assert rc == 2 and "did not write" in capsys.readouterr().err
    assert (tmp_path / "other" / "notes.txt").read_text() == "mine"
    # resume goes on from the newest checkpoint to the new total, adding to the curve
    before = open(os.path.join(tiny_run, "curve.csv")).read().splitlines()
    rc = train_main(["--scenario", "sync", "--out", tiny_run, "--timesteps", "2048",
                     "--resume"] + TINY)
    assert rc == 0
    info = json.load(open(os.path.join(tiny_run, "train_info.json")))
    assert info["timesteps"] >= 2048 and len(info["segments"]) == 2
    after = open(os.path.join(tiny_run, "curve.csv")).read().splitlines()
    assert after[:len(before)] == before and len(after) > len(before)


def test_overwrite_replaces_only_a_run_this_tool_wrote(tiny_run, tmp_path, capsys):
    """Files named like a run's (a model.zip, an eval.json, a hand-written config.yaml) are not
    a run's: --overwrite refuses them, deleting nothing; a run's config.yaml carries the mark."""
    assert open(os.path.join(tiny_run, "config.yaml")).readline().rstrip() == tc.RUN_MARK
    mine = tmp_path / "mine"
    mine.mkdir()
    files = {"model.zip": "x", "eval.json": '{"mine": 1}', "config.yaml": "# mine\nnum_envs: 4\n"}
    for name, text in files.items():
        (mine / name).write_text(text)
    rc = train_main(["--config", str(mine / "config.yaml"), "--out", str(mine), "--timesteps",
                     "512", "--overwrite"] + TINY)
    assert rc == 2 and "holds no run this tool wrote" in capsys.readouterr().err
    assert {p.name: p.read_text() for p in mine.iterdir()} == files


def test_an_empty_scenario_name_is_refused_not_the_defaults(tmp_path, capsys):
    rc = train_main(["--scenario", "", "--out", str(tmp_path / "x"), "--timesteps", "512"] + TINY)
    assert rc == 2 and "config name ''" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_a_key_given_twice_in_a_config_is_refused(tmp_path):
    path = tmp_path / "twice.yaml"
    path.write_text("scenario: sync\nnum_envs: 4\nppo:\n  n_steps: 64\nnum_envs: 64\n")
    with pytest.raises(ValueError, match=r"line 5, column 1: key 'num_envs' is given twice"):
        tc.load_config(str(path))
    path.write_text("scenario: sync\nppo:\n  n_steps: 64\n  n_steps: 32\n")
    with pytest.raises(ValueError, match=r"line 4, column 3: key 'n_steps' is given twice"):
        tc.load_config(str(path))


def _tiny(out, *extra):
    return train_main(["--scenario", "sync", "--out", str(out), "--timesteps", "1024",
                       "--override", "max_steps=40"] + TINY + list(extra))


def _files(out):
    return {p: open(os.path.join(out, p), "rb").read() for p in ("config.yaml", "curve.csv",
                                                                 "train_info.json")}


def test_a_resume_keeps_the_runs_own_settings_and_refuses_others(tmp_path, capsys):
    """--resume runs the run's config.yaml: without --timesteps it keeps the run's target (it
    took the shipped YAML's 20M); a setting given anew that differs from the run's is refused,
    naming it, with the run unchanged; a setting equal to the run's is taken."""
    out = tmp_path / "run"
    assert _tiny(out) == 0
    done = json.load(open(out / "train_info.json"))["timesteps"]
    before = _files(out)
    for extra, words in ((["--num-envs", "3"], "num_envs 3 (the run: 2)"),
                         (["--set", "ppo.learning_rate=0.5"], "ppo.learning_rate 0.5 (the run: "),
                         (["--override", "max_steps=41"], "overrides.max_steps 41 (the run: 40)"),
                         # below the run's eval_seeds=2: the change is named, not that rule
                         (["--seed", "1"], "seed 1 (the run: ")):
        rc = train_main(["--scenario", "sync", "--out", str(out), "--resume"] + TINY + extra)
        err = capsys.readouterr().err
        assert rc == 2 and words in err and err.count("\n") == 1, err
        assert _files(out) == before
    rc = train_main(["--scenario", "crowd", "--out", str(out), "--resume", "--no-progress"])
    assert rc == 2 and "scenario 'crowd' (the run: 'sync')" in capsys.readouterr().err
    # the run's own 1,024 are met: nothing is trained, and no file is written again
    every = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    rc = train_main(["--scenario", "sync", "--out", str(out), "--resume"] + TINY)
    assert rc == 0
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == every
    info = json.load(open(out / "train_info.json"))
    assert info["timesteps"] == done and len(info["segments"]) == 1
    printed = capsys.readouterr().out
    assert f"trained to {done} agent-steps already" in printed and "kept as it is" in printed
    assert "evaluation on seeds 0..1:" in printed  # the run's eval_seeds=2
    # a missing eval.json is made again, and only it
    (out / "eval.json").unlink()
    assert train_main(["--scenario", "sync", "--out", str(out), "--resume"] + TINY) == 0
    assert (out / "eval.json").read_bytes() == every[out / "eval.json"]


def test_an_interrupted_run_keeps_a_checkpoint_and_its_segment(tmp_path, capsys, monkeypatch):
    """Ctrl-C before the first checkpoint: what was trained is saved as a checkpoint and its
    segment (command, wall time, interrupted) recorded, so --resume goes on from it and
    train_info.json keeps both segments."""
    from stable_baselines3 import PPO

    real, calls = PPO.train, []

    def cut(self):
        calls.append(1)
        if len(calls) == 1:  # the first rollout collected (512 agent-steps), not trained on
            raise KeyboardInterrupt
        return real(self)

    monkeypatch.setattr(PPO, "train", cut)
    out = tmp_path / "run"
    assert _tiny(out, "--set", "checkpoint_every=100000") == 130
    err = capsys.readouterr().err
    assert "a checkpoint at 512 agent-steps" in err and "--resume" in err, err
    assert sorted(os.listdir(out / "checkpoints")) == ["model_512.zip", "vecnormalize_512.pkl"]
    info = json.load(open(out / "train_info.json"))
    first = info["segments"][0]
    assert first["interrupted"] and first["to_timesteps"] == 512 and info["timesteps"] == 512
    assert "checkpoint_every=100000" in first["command"]
    monkeypatch.setattr(PPO, "train", real)
    assert train_main(["--scenario", "sync", "--out", str(out), "--resume"] + TINY +
                      ["--set", "checkpoint_every=100000"]) == 0
    info = json.load(open(out / "train_info.json"))
    assert [s["from_timesteps"] for s in info["segments"]] == [0, 512]
    assert info["timesteps"] >= 1024 and "interrupted" not in info["segments"][1]
    # cut in the last update: the checkpoint is at the target, the run not finished; a resume
    # trains nothing and writes the final files from it
    calls.clear()
    monkeypatch.setattr(PPO, "train", cut)
    last = tmp_path / "last"
    assert _tiny(last, "--set", "checkpoint_every=100000", "--timesteps", "512") == 130
    capsys.readouterr()
    monkeypatch.setattr(PPO, "train", real)
    assert train_main(["--scenario", "sync", "--out", str(last), "--resume"] + TINY +
                      ["--set", "checkpoint_every=100000"]) == 0
    info = json.load(open(last / "train_info.json"))
    assert [(s["from_timesteps"], s["to_timesteps"]) for s in info["segments"]] == \
        [(0, 512), (512, 512)]
    assert all((last / f).exists() for f in ("model.zip", "vecnormalize.pkl", "policy.npz",
                                             "eval.json"))
    # cut before anything was trained: nothing to resume, and it says so
    monkeypatch.setattr(PPO, "collect_rollouts",
                        lambda self, *a, **k: (_ for _ in ()).throw(KeyboardInterrupt))
    assert _tiny(tmp_path / "early") == 130
    err = capsys.readouterr().err
    assert "holds no checkpoint" in err and "run the same command with --overwrite" in err


def test_a_resume_from_an_earlier_checkpoint_moves_the_later_curve_rows_aside(tmp_path):
    """Rows of curve.csv beyond the checkpoint a resume starts from (training redone now) go to
    curve_discarded.csv, so timesteps only rise in curve.csv and wall_s goes on from its last
    row kept instead of from 0."""
    out = tmp_path / "run"
    assert _tiny(out, "--set", "checkpoint_every=256") == 0
    ckpts = sorted(int(f[6:-4]) for f in os.listdir(out / "checkpoints") if f.endswith(".zip"))
    back = ckpts[0]
    for f in os.listdir(out / "checkpoints"):  # an interruption just after the first one
        if not f.endswith(f"_{back}.zip") and not f.endswith(f"_{back}.pkl"):
            os.remove(out / "checkpoints" / f)
    rows = open(out / "curve.csv").read().splitlines()
    beyond = [r for r in rows[1:] if int(r.split(",")[0]) > back]
    assert beyond  # the case: rows the checkpoint does not hold
    assert train_main(["--scenario", "sync", "--out", str(out), "--resume", "--timesteps",
                       "1024"] + TINY + ["--set", "checkpoint_every=256"]) == 0
    steps = [int(r.split(",")[0]) for r in open(out / "curve.csv").read().splitlines()[1:]]
    wall = [float(r.split(",")[1]) for r in open(out / "curve.csv").read().splitlines()[1:]]
    assert steps == sorted(steps) and len(set(steps)) == len(steps) and steps[-1] >= 1024
    assert wall == sorted(wall)
    moved = open(out / "curve_discarded.csv").read().splitlines()
    assert moved[0] == rows[0] and moved[1:] == beyond


def test_ctrl_c_stops_training_at_a_step_and_keeps_a_whole_checkpoint(tmp_path, capsys,
                                                                       monkeypatch):
    """A SIGINT during training (here sent while the first rollout is trained on) only asks
    to stop: training goes on to the next env step, then stops, saves a checkpoint there and
    exits 130; the checkpoint loads and --resume finishes the run."""
    import signal

    from stable_baselines3 import PPO

    real, calls = PPO.train, []

    def interrupt_once(self):
        calls.append(1)
        if len(calls) == 1:
            os.kill(os.getpid(), signal.SIGINT)  # handled: the update below still runs whole
        return real(self)

    monkeypatch.setattr(PPO, "train", interrupt_once)
    out = tmp_path / "run"
    assert _tiny(out, "--set", "checkpoint_every=100000") == 130
    assert "a checkpoint at 520 agent-steps" in capsys.readouterr().err  # 512 + one step of 8
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # put back
    assert len(calls) == 1  # the update the signal came in ran to its end, no later one
    monkeypatch.setattr(PPO, "train", real)
    assert train_main(["--scenario", "sync", "--out", str(out), "--resume"] + TINY +
                      ["--set", "checkpoint_every=100000"]) == 0
    info = json.load(open(out / "train_info.json"))
    assert info["segments"][0]["interrupted"] and info["segments"][1]["from_timesteps"] == 520


def test_an_interrupted_training_says_so_in_one_line_and_a_key_error_is_unquoted(
        tmp_path, capsys, monkeypatch):
    import training.train as tt

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(tt, "train", interrupted)
    assert train_main(["--scenario", "sync", "--out", str(tmp_path / "r")] + TINY) == 130
    err = capsys.readouterr().err
    assert err.startswith("interrupted before any training step was kept: ") and \
        "run the same command again)" in err and err.count("\n") == 1
    assert train_main(["--scenario", "nosuch", "--out", str(tmp_path / "s")] + TINY) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and not err.startswith("error: \"") and "nosuch" in err


def test_export_refuses_a_directory_or_a_missing_folder_naming_the_users_path(
        tiny_run, tmp_path, capsys):
    from training.export import main as export_main

    folder = tmp_path / "existing"
    folder.mkdir()
    (folder / "notes.txt").write_text("mine")
    assert export_main([tiny_run, "--out", str(folder), "--overwrite"]) == 2
    err = capsys.readouterr().err
    assert f"{str(folder)!r} is a directory" in err and ".tmp" not in err
    assert os.listdir(folder) == ["notes.txt"] and os.listdir(tmp_path) == ["existing"]
    missing = tmp_path / "missing" / "x.npz"
    assert export_main([tiny_run, "--out", str(missing)]) == 2
    err = capsys.readouterr().err
    assert f"{str(missing)!r}" in err and "does not exist" in err and ".tmp" not in err
    assert os.listdir(tmp_path) == ["existing"]
    # a file path is written, and replaced only with --overwrite
    path = tmp_path / "p.npz"
    assert export_main([tiny_run, "--out", str(path)]) == 0
    assert export_main([tiny_run, "--out", str(path)]) == 2
    assert "exists" in capsys.readouterr().err
    assert export_main([tiny_run, "--out", str(path), "--overwrite"]) == 0
    assert sorted(os.listdir(tmp_path)) == ["existing", "p.npz"]
    if os.path.isdir("/proc"):  # a folder that takes no new file
        assert export_main([tiny_run, "--out", "/proc/p.npz"]) == 2
        err = capsys.readouterr().err
        assert "cannot write '/proc/p.npz'" in err and ".tmp" not in err and err.count("\n") == 1


def test_a_failed_export_write_leaves_no_temp_file_and_the_old_file_intact(tmp_path,
                                                                           monkeypatch):
    from training.export import write_policy_file

    path = tmp_path / "policy.npz"
    path.write_bytes(b"old")

    def fail(*args):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", fail)
    layers = [(np.ones((2, 3)), np.zeros(2))]
    with pytest.raises(OSError, match="disk full"):
        write_policy_file(str(path), layers, None, "tanh", {}, overwrite=True)
    assert os.listdir(tmp_path) == ["policy.npz"] and path.read_bytes() == b"old"


@pytest.mark.parametrize("extra", [["--residual", "avoidance"], ["--safety-filter"]])
def test_residual_and_filtered_training_run_and_load(extra, tmp_path):
    from baselines.evaluate import evaluate
    from training import load_policy

    out = str(tmp_path / "run")
    rc = train_main(["--scenario", "formation_obstacles", "--out", out, "--timesteps", "768",
                     "--override", "max_steps=30"] + TINY + extra)
    assert rc == 0
    res = evaluate("formation_obstacles", lambda env: load_policy(out, env), [0],
                   overrides={"max_steps": 30, "n_nearby": 5, "reward_mode": "log_progress",
                              "effort_weight": 0.01}, record=False)
    assert res.summary["episodes"] == 1


def test_residual_policy_with_zero_output_is_its_base_policy(tiny_run, tmp_path):
    """``residual_action(base, 0, s) = base``: a residual MLP whose last layer is zero acts as
    its base policy, in the harness, bit for bit."""
    from baselines.evaluate import evaluate
    from training.policy import load_policy

    data = dict(np.load(os.path.join(tiny_run, "policy.npz")))
    k = max(int(key[1:]) for key in data if key.startswith("w"))
    data[f"w{k}"] = np.zeros_like(data[f"w{k}"])
    data[f"b{k}"] = np.zeros_like(data[f"b{k}"])
    meta = json.loads(str(data["meta"]))
    meta.update(residual="passivity", residual_scale=0.5)
    data["meta"] = np.str_(json.dumps(meta))
    path = str(tmp_path / "residual.npz")
    np.savez(path, **data)
    kw = dict(overrides={"reward_mode": "log_progress", "max_steps": 40}, record=False)
    a = evaluate("sync", lambda env: load_policy(path, env), [1], **kw)
    b = evaluate("sync", "passivity", [1], **kw)
    assert a.rows[0]["final_e_p"] == b.rows[0]["final_e_p"]
    assert a.rows[0]["effort"] == b.rows[0]["effort"]


def test_compare_on_a_tiny_episode_count(tiny_run, tmp_path, monkeypatch):
    import training.shipped as shipped
    from training import compare

    root = tmp_path / "policies"
    shutil.copytree(tiny_run, root / "tiny_sync")
    monkeypatch.setattr(shipped, "POLICY_DIR", str(root))
    assert shipped.shipped_policies()["tiny_sync"][0] == "sync"
    out = tmp_path / "cmp"
    rc = compare.main(["--policy", "tiny_sync", "--episodes", "1", "--out", str(out), "--quiet"])
    assert rc == 0
    text = (out / "tiny_sync" / "results.md").read_text()
    assert "learned (tiny_sync)" in text and "| passivity |" in text
    assert (out / "tiny_sync" / "compare_e_p.png").exists()
    assert compare.main(["--policy", "tiny_sync", "--episodes", "1", "--out", str(out)]) == 2
    # the learned entries' runs name the policy file they ran, by its digest
    import hashlib

    digest = hashlib.sha256((root / "tiny_sync" / "policy.npz").read_bytes()).hexdigest()
    for entry in (out / "tiny_sync").iterdir():
        if entry.is_dir():
            ident = json.loads((entry / "run.json").read_text())
            assert ident.get("source") == (f"policy.npz sha256 {digest}"
                                           if entry.name.startswith("learned") else None)
    # --resume of a finished comparison runs nothing and draws nothing again; a plot that is
    # missing is drawn again with its entry's other files, the overlays (same data) kept
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*.png")}
    resume = ["--policy", "tiny_sync", "--episodes", "1", "--out", str(out), "--quiet",
              "--resume"]
    assert compare.main(resume) == 0
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*.png")} == stamps
    gone = next(p for p in stamps if p.parent.parent == out / "tiny_sync")
    gone.unlink()
    assert compare.main(resume) == 0
    redrawn = {p for p in out.rglob("*.png") if p.stat().st_mtime_ns != stamps.get(p)}
    assert gone in redrawn and all(p.parent == gone.parent for p in redrawn)
    # the overlays' drawing code changed (as an upgrade would): they are drawn again, the
    # entries' plots (other code) and every table kept
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*.png")}
    tables = {p: p.read_bytes() for p in out.rglob("results.*")}
    monkeypatch.setattr(compare, "OVERLAY_CODE", compare.OVERLAY_CODE + ("baselines.report",))
    assert compare.main(resume) == 0
    redrawn = {p for p, t in stamps.items() if p.stat().st_mtime_ns != t}
    overlays = {p for p in stamps if p.name.startswith("compare_")}
    assert overlays and redrawn == overlays
    assert {p: p.read_bytes() for p in tables} == tables
    # a resume with one more seed, cut while it drew the overlays, then resumed: every file as
    # a straight two-seed comparison leaves it (run.json aside)
    real = compare.overlay_plots

    def cut(results, folder, title):
        real(results[:1], folder, title)
        raise KeyboardInterrupt

    two = resume[:]
    two[two.index("1")] = "2"
    monkeypatch.setattr(compare, "overlay_plots", cut)
    assert compare.main(two) == 130
    monkeypatch.setattr(compare, "overlay_plots", real)
    assert compare.main(two) == 0
    straight = tmp_path / "straight"
    assert compare.main(two[:two.index("--out") + 1] + [str(straight), "--quiet"]) == 0

    def files(root):
        return {p.relative_to(root): p.read_bytes() for p in root.rglob("*")
                if p.is_file() and p.name != "run.json"}

    assert files(out) == files(straight)
    assert not list(out.rglob(".tmp-*"))
    # and --no-plots leaves none of the earlier plots (as a straight run without them)
    assert compare.main(two + ["--no-plots"]) == 0
    assert not list(out.rglob("*.png"))
    # --overwrite refuses a foreign file, even inside an entry folder, and deletes nothing
    entry = next(p for p in (out / "tiny_sync").iterdir() if p.is_dir())
    (entry / "notes.txt").write_text("mine")
    (out / "tiny_sync" / "results.md").write_text("stale")
    again = ["--policy", "tiny_sync", "--episodes", "1", "--out", str(out), "--quiet",
             "--no-plots", "--overwrite"]
    assert compare.main(again) == 2
    assert (out / "tiny_sync" / "results.md").read_text() == "stale"
    # without it, --overwrite replaces every file of the earlier run
    (entry / "notes.txt").unlink()
    assert compare.main(again) == 0
    assert "learned (tiny_sync)" in (out / "tiny_sync" / "results.md").read_text()
    assert not (out / "tiny_sync" / "compare_e_p.png").exists()  # deleted, not written again


def _files(root):
    return {p: p.read_bytes() for p in root.rglob("*") if p.is_file()}


def _compare(out, *extra):
    from training import compare

    return compare.main(["--policy", "sync", "--episodes", "1", "--out", str(out), "--quiet",
                         "--no-plots", *extra])


def test_compare_takes_a_training_run_of_ones_own(tiny_run, tmp_path, capsys, monkeypatch):
    """--run FOLDER compares a run of training.train as a shipped policy is (its learned
    entries beside its baseline), alone or with shipped ones; a folder that is no run, or whose
    name is a shipped policy's, is refused naming it, before anything runs."""
    from training import compare
    from training.shipped import shipped_policies

    mine = tmp_path / "my_run"
    shutil.copytree(tiny_run, mine)
    assert compare.main(["--run", str(mine), "--episodes", "1", "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "learned (my_run)" in text and "| passivity |" in text
    assert "learned (sync)" not in text  # --run alone: only the run
    out = tmp_path / "cmp"
    assert compare.main(["--run", str(mine), "--policy", "sync", "--episodes", "1", "--quiet",
                         "--no-plots", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "learned (my_run)" in text and "learned (sync)" in text
    assert (out / "my_run" / "results.md").exists() and (out / "sync" / "results.md").exists()
    assert "my_run" not in shipped_policies()  # only inside the comparison
    from training.shipped import run_folders

    monkeypatch.chdir(mine)  # "." is the folder's own name; the same folder twice, once
    assert run_folders([".", str(mine) + os.sep, str(mine)]) == {"my_run": str(mine)}
    for folder, words in ((tiny_run, "taken by a shipped policy"), (tmp_path, "no policy.npz")):
        assert compare.main(["--run", str(folder), "--episodes", "1", "--quiet"]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"error: --run {str(folder)!r}") and words in err, err


def test_compare_resume_refuses_a_directory_holding_no_comparison(tmp_path, capsys):
    notes = tmp_path / "d"
    notes.mkdir()
    (notes / "results.md").write_text("MY NOTES\n")
    assert _compare(notes, "--resume") == 2
    assert "holds no run of this tool to resume" in capsys.readouterr().err
    assert os.listdir(notes) == ["results.md"]
    assert (notes / "results.md").read_text() == "MY NOTES\n"
    # a comparison resumes; one of other settings does not
    out = tmp_path / "cmp"
    assert _compare(out) == 0
    before = _files(out)
    assert _compare(out, "--resume") == 0
    assert _files(out) == before
    assert _compare(out, "--resume", "--n-agents", "4") == 2
    assert "holds another run (n_agents" in capsys.readouterr().err
    assert _files(out) == before


def test_compare_overwrite_refuses_files_of_others_and_deletes_none(tmp_path, capsys):
    from baselines.evaluate import main as evaluate_main

    # the audit's case: a project folder whose docs hold result files of other runs
    proj = tmp_path / "proj"
    shutil.copytree(os.path.join(os.path.dirname(os.path.dirname(__file__)), "docs"),
                    proj / "docs")
    before = _files(proj)
    assert any(p.name in ("summary.json", "results.md") for p in before)
    assert _compare(proj, "--overwrite") == 2
    err = capsys.readouterr().err
    assert "holds files this tool did not write" in err and "docs/SPEC.md" in err
    assert repr(str(proj)) in err
    assert _files(proj) == before
    # baselines.evaluate (one pair, or a table) does not overwrite a comparison ...
    out = tmp_path / "cmp"
    assert _compare(out) == 0
    before = _files(out)
    for table in ([], ["--table"]):
        assert evaluate_main(["--scenario", "sync", "--policy", "passivity", "--episodes", "1",
                              "--out", str(out), "--quiet", "--no-plots", "--overwrite",
                              *table]) == 2
        assert "did not write" in capsys.readouterr().err
        assert _files(out) == before
    # ... nor a comparison a table
    table = tmp_path / "table"
    assert evaluate_main(["--table", "--scenario", "sync", "--policy", "passivity", "--episodes",
                          "1", "--out", str(table), "--quiet", "--no-plots",
                          "--override", "max_steps=5"]) == 0
    kept = _files(table)
    assert _compare(table, "--overwrite") == 2
    assert "did not write (results.json)" in capsys.readouterr().err
    assert _files(table) == kept
    # files laid out as a comparison's, but no run.json of one: not this tool's run
    unmarked = tmp_path / "unmarked"
    shutil.copytree(out, unmarked)
    (unmarked / "run.json").unlink()
    kept = _files(unmarked)
    assert _compare(unmarked, "--overwrite") == 2
    assert "holds no run of training.compare" in capsys.readouterr().err
    assert _files(unmarked) == kept
    # a comparison replaces its own earlier run
    (out / "sync" / "compare_e_p.png").write_bytes(b"old plot")
    assert _compare(out, "--overwrite") == 0
    assert not (out / "sync" / "compare_e_p.png").exists()
    assert "passivity" in (out / "sync" / "results.md").read_text()


@pytest.mark.parametrize("argv, words", [
    (["--policy", "sync", "--n-agents", "5"],
     ["shipped policy 'sync'", "has 4 bodies", "n_agents = 5"]),
    (["--n-agents", "3"], ["shipped policy 'sync'", "has 4 bodies", "n_agents = 3"]),
    (["--policy", "crowd", "--n-agents", "1"], ["--n-agents 1", "'n_agents'", ">= 2", "got 1"]),
    (["--policy", "crowd", "--n-agents", "5", "5"], ["--n-agents: 5 given more than once"]),
    (["--policy", "crowd", "--policy", "sync", "--n-agents", "8", "4"],
     ["shipped policy 'sync'", "n_agents = 8"]),
])
def test_compare_checks_every_n_agents_before_any_work(argv, words, tmp_path, capsys):
    from training import compare

    out = tmp_path / "cmp"
    assert compare.main(argv + ["--episodes", "1", "--out", str(out), "--quiet"]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and "==" not in captured.err  # no entry ran
    assert captured.err.startswith("error: ") and captured.err.count("\n") == 1
    for w in words:
        assert w in captured.err, (w, captured.err)
    assert not out.exists()


def test_a_bad_override_leaves_no_out_directory(tmp_path, capsys):
    out = tmp_path / "run"
    rc = train_main(["--scenario", "sync", "--out", str(out), "--timesteps", "64",
                     "--override", "n_agents=abc"] + TINY)
    assert rc == 2 and "'n_agents'" in capsys.readouterr().err
    assert not out.exists()


def _missing(*packages) -> str:
    """Code that makes ``packages`` unimportable in a fresh interpreter as a missing install
    does (``ModuleNotFoundError`` on import, nothing in ``sys.modules``: a ``None`` there reads
    as an imported package to scipy's array-API probe, which then fails on ``torch.Tensor``)."""
    return f"""
import importlib.abc, sys
class _Missing(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in {packages!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
sys.meta_path.insert(0, _Missing())
"""


def test_the_main_command_runs_without_the_training_extra(tmp_path):
    """``python -m training.compare`` (the README's main job) with what its install line
    (core and ``render`` dependencies) leaves out made unimportable: one shipped policy, one
    seed. (PyYAML, read by compare, was only in the training extra: a fresh install failed.)"""
    from training.shipped import shipped_policies

    if not shipped_policies():
        pytest.skip("no shipped policies yet")
    name = sorted(shipped_policies())[0]
    out = str(tmp_path / "cmp")
    # any import of these raises ImportError: the training and test extras beyond the core and
    # render dependencies of pyproject.toml
    code = _missing('torch', 'stable_baselines3', 'tensorboard', 'tqdm', 'rich', 'supersuit',
                    'ray') + f"""
import runpy, sys
sys.argv = ['training.compare', '--policy', {name!r}, '--episodes', '1', '--out', {out!r},
            '--quiet']
runpy.run_module('training.compare', run_name='__main__')
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    assert proc.returncode == 0, proc.stderr
    assert f"learned ({name})" in proc.stdout
    assert os.path.exists(os.path.join(out, name, "results.md"))


@pytest.mark.parametrize("module, args", [
    ("baselines.evaluate", ["--scenario", "sync", "--policy", "passivity", "--episodes", "1"]),
    ("training.compare", ["--episodes", "1", "--quiet"])])
def test_results_need_no_matplotlib_without_plots(module, args, tmp_path):
    """``--out DIR --no-plots`` writes every result with matplotlib unimportable (the rllib
    extra alone has none: the series' padding lived beside the plots)."""
    from training.shipped import shipped_policies

    if module == "training.compare":
        if not shipped_policies():
            pytest.skip("no shipped policies yet")
        args = args + ["--policy", sorted(shipped_policies())[0]]
    out = str(tmp_path / "out")
    code = _missing('matplotlib', 'torch', 'stable_baselines3') + f"""
import runpy, sys
sys.argv = [{module!r}] + {args!r} + ['--out', {out!r}, '--no-plots']
runpy.run_module({module!r}, run_name='__main__')
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    assert proc.returncode == 0, proc.stderr
    assert any(f.endswith(("summary.json", "results.json")) for _, _, fs in os.walk(out)
               for f in fs)


def test_every_shipped_policy_loads_on_its_scenario_and_acts_in_its_action_space():
    from envs import rigid_body_sync_v0
    from training import load_policy
    from training.shipped import shipped_policies

    shipped = shipped_policies()
    for name, (scenario, overrides, path, baseline) in shipped.items():
        import baselines

        assert baseline in baselines.POLICIES, name
        for f in ("policy.npz", "config.yaml", "curve.csv", "train_info.json", "model.zip",
                  "vecnormalize.pkl"):
            assert os.path.exists(os.path.join(path, f)), (name, f)
        env = rigid_body_sync_v0.parallel_env(scenario, **overrides)
        obs, infos = env.reset(seed=0)
        acts = load_policy(path, env).act(obs, infos)
        for a in env.agents:
            assert env.action_space(a).contains(acts[a]), (name, a)
        info = json.load(open(os.path.join(path, "train_info.json")))
        assert info["timesteps"] > 0 and info["wall_s"] > 0 and info["segments"][0]["command"]


def test_each_shipped_policy_was_trained_by_its_shipped_config():
    """``training/configs/<name>.yaml`` is the config a shipped policy ran with, so that
    ``python -m training.train --scenario <name>`` reproduces it."""
    from training.shipped import shipped_policies

    for name, (_, _, path, _) in shipped_policies().items():
        shipped = tc.load_config(tc.config_path(name))
        as_run = tc.load_config(os.path.join(path, "config.yaml"))
        assert shipped == as_run, name


@pytest.mark.parametrize("backend, module", [("sb3", "torch"), ("sb3", "stable_baselines3"),
                                             ("rllib", "ray")])
def test_training_without_its_extra_says_what_to_install(backend, module, tmp_path):
    code = f"""
import sys
from pathlib import Path
sys.modules[{module!r}] = None
import importlib.util
find = importlib.util.find_spec
importlib.util.find_spec = lambda m, *a: None if m == {module!r} else find(m, *a)
from training.train import main
sys.exit(main(['--backend', {backend!r}, '--scenario', 'sync', '--out', {str(tmp_path / 'o')!r}]))
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    assert f"needs {module!r}, which is not installed" in proc.stderr
    assert "pip install" in proc.stderr
    assert not (tmp_path / "o").exists()


def test_make_vec_env_without_sb3_says_what_to_install():
    code = """
import sys
from pathlib import Path
sys.modules['stable_baselines3'] = None
from training import load_policy  # numpy only: fine
from training import make_vec_env
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    assert proc.returncode == 1
    assert ("training.make_vec_env needs 'stable_baselines3', which is not installed; install "
            "the training extra: pip install") in proc.stderr


def test_the_progress_bar_counts_the_whole_rollouts_ppo_runs():
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("rich")
    import warnings
    from types import SimpleNamespace

    from training.train import _rollout_progress_bar

    bar = _rollout_progress_bar(16384)
    bar.locals = {"total_timesteps": 16384 + 40000}  # a resume: 16,384 done, 40,000 to go
    bar.model = SimpleNamespace(num_timesteps=16384)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # tqdm.rich is experimental
        bar._on_training_start()
    try:
        assert bar.pbar.total == 3 * 16384  # what PPO runs: whole rollouts
    finally:
        bar.pbar.close()


def test_minibatch_note_names_the_rollout_and_a_batch_size_that_divides_it():
    from training.train import minibatch_note

    assert minibatch_note(128, 32 * 4, 4096, 4) is None  # 16,384 = 4 x 4,096
    note = minibatch_note(128, 4 * 4, 4096, 4)
    assert "128 x num_envs 4 x n_agents 4 = 2048" in note and "one mini-batch of 2048" in note
    assert "ppo.batch_size=2048" in note
    note = minibatch_note(100, 3 * 7, 256, 7)  # 2,100 = 8 x 256 + 52
    assert "8 mini-batch(es) of 256 and one of 52" in note
    suggested = int(note.split("ppo.batch_size=")[1].split(",")[0])
    assert 2100 % suggested == 0 and 2 <= suggested <= 256
    assert "ppo.batch_size=" not in minibatch_note(4099, 1, 4096, 1)  # a prime: no factor


def test_a_batch_size_that_does_not_divide_the_rollout_is_noted_once(tmp_path, capsys, recwarn):
    """The CLI's own note (rollout 64 x 2 envs x 4 bodies = 512, batch 300) instead of SB3's
    UserWarning, and the run goes on."""
    out = str(tmp_path / "run")
    rc = train_main(["--scenario", "sync", "--out", out, "--timesteps", "512",
                     "--override", "max_steps=40"] + TINY + ["--set", "ppo.batch_size=300",
                                                             "--set", "eval_seeds=0"])
    assert rc == 0
    err = capsys.readouterr().err
    assert err.count("not a multiple of ppo.batch_size 300") == 1
    assert "1 mini-batch(es) of 300 and one of 212" in err
    assert not [w for w in recwarn if "mini-batch size" in str(w.message)]


def test_compare_stops_on_a_damaged_policy_file_naming_it(tiny_run, tmp_path, capsys):
    """A learned policy whose file is damaged (a NaN weight) is an error naming the file, exit 2:
    not a "not applicable" footnote beside an exit 0."""
    from training import compare

    mine = tmp_path / "damaged"
    shutil.copytree(tiny_run, mine)
    with np.load(mine / "policy.npz") as z:
        arrays = {k: z[k] for k in z.files}
    arrays["w0"] = arrays["w0"].copy()
    arrays["w0"].flat[0] = np.nan
    np.savez(mine / "policy.npz", **arrays)
    assert compare.main(["--run", str(mine), "--episodes", "1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "\nerror: policy file" in err and "policy.npz: w0 must be finite" in err, err


def test_a_resume_of_a_run_with_damaged_records_changes_nothing(tiny_run, tmp_path, capsys):
    """A damaged train_info.json, curve.csv row or checkpoint stops a resume with one line
    naming the file, before any file of the run is written."""
    from training.run_dir import latest_checkpoint

    def damaged(name, edit):
        run = tmp_path / name
        shutil.copytree(tiny_run, run)
        edit(run)
        before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
        rc = train_main(["--scenario", "sync", "--out", str(run), "--timesteps", "4096",
                         "--resume"] + TINY)
        err = capsys.readouterr().err
        assert rc == 2 and err.count("\n") == 1 and err.startswith("error: --resume"), err
        assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before
        return err

    def cut(path, keep=40):
        path.write_bytes(path.read_bytes()[:keep])

    assert "train_info.json cannot be read" in damaged(
        "info", lambda run: cut(run / "train_info.json"))
    assert "curve.csv, row 1: timesteps 'abc512'" in damaged(
        "curve", lambda run: (run / "curve.csv").write_text(
            (run / "curve.csv").read_text().replace("\n", "\nabc", 1)))
    assert "cannot be read (" in damaged(
        "ckpt", lambda run: cut(Path(latest_checkpoint(str(run))[2])))


def _files(run):
    return {p: p.read_bytes() for p in Path(run).rglob("*") if p.is_file()}


def test_a_run_whose_config_was_edited_is_refused_by_resume_export_and_compare(
        tiny_run, tmp_path, capsys):
    """config.yaml carries the digest of its settings: an edit (here the seed, of which SB3's
    model file keeps its own) stops a resume, an export and compare's unseen-seed check, each
    naming the file, before any work; the file as written passes."""
    from training import compare
    from training.export import main as export_main

    assert tc.load_run_config(os.path.join(tiny_run, "config.yaml"))["scenario"] == "sync"
    run = tmp_path / "edited"
    shutil.copytree(tiny_run, run)
    path = run / "config.yaml"
    seed = tc.load_config(str(path))["seed"]
    assert f"\nseed: {seed}\n" in path.read_text()
    path.write_text(path.read_text().replace(f"\nseed: {seed}\n", "\nseed: 500\n"))
    before = _files(run)
    for call in (lambda: train_main(["--scenario", "sync", "--out", str(run), "--timesteps",
                                     "4096", "--resume"] + TINY),
                 lambda: export_main([str(run), "--out", str(tmp_path / "p.npz")]),
                 lambda: compare.main(["--run", str(run), "--episodes", "1", "--quiet"])):
        assert call() == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"{path} was edited after the run wrote it" in err, err
    assert _files(run) == before and not (tmp_path / "p.npz").exists()
    # the same file with CRLF line ends (git's autocrlf) is the same settings; edited, refused
    crlf = tmp_path / "crlf.yaml"
    crlf.write_bytes(open(os.path.join(tiny_run, "config.yaml"), "rb").read().replace(
        b"\n", b"\r\n"))
    assert tc.load_run_config(str(crlf))["seed"] == seed
    crlf.write_bytes(crlf.read_bytes().replace(f"seed: {seed}".encode(), b"seed: 500"))
    with pytest.raises(ValueError, match="was edited after the run wrote it"):
        tc.load_run_config(str(crlf))


def test_a_resume_whose_config_no_longer_fits_its_checkpoints_says_so(tiny_run, tmp_path,
                                                                      capsys):
    """A config without the digest line (written before it) that was edited to another
    observation size: the checkpoint's spaces do not fit, and the message says the config is
    not the run's, not that one checkpoint is damaged."""
    import yaml

    run = tmp_path / "old"
    shutil.copytree(tiny_run, run)
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    cfg["overrides"]["n_nearby"] = 2
    (run / "config.yaml").write_text(tc.RUN_MARK + "\n" + yaml.safe_dump(cfg, sort_keys=False))
    before = _files(run)
    rc = train_main(["--scenario", "sync", "--out", str(run), "--timesteps", "4096",
                     "--resume"] + TINY)
    err = capsys.readouterr().err
    assert rc == 2 and "does not fit the env" in err and "every checkpoint" in err, err
    assert "remove" not in err  # not the advice for one damaged checkpoint
    assert _files(run) == before


def test_overwrite_refuses_a_rollout_too_big_for_memory_before_clearing_the_run(
        tiny_run, tmp_path, capsys, monkeypatch):
    import training.train as tt

    run = tmp_path / "ow"
    shutil.copytree(tiny_run, run)
    before = _files(run)
    pages = {"SC_PAGE_SIZE": 4096, "SC_PHYS_PAGES": 16}  # 64 kB: the env fits, its rollouts not
    sysconf = os.sysconf
    monkeypatch.setattr(tt.os, "sysconf", lambda name: pages.get(name) or sysconf(name))
    rc = train_main(["--scenario", "sync", "--out", str(run), "--timesteps", "1024",
                     "--overwrite"] + TINY)
    err = capsys.readouterr().err
    assert rc == 2 and "rollout buffer would take" in err, err
    assert _files(run) == before


def test_compare_refuses_a_run_folder_whose_policy_file_is_another_runs(tiny_run, tmp_path,
                                                                         capsys):
    """policy.npz records the seed and num_envs it trained with: beside a config.yaml that says
    otherwise, the unseen-seed check would read the wrong starts, so compare refuses. A run
    named like compare's own top-level files is refused too."""
    from training import compare

    run = tmp_path / "mixed"
    shutil.copytree(tiny_run, run)
    with np.load(run / "policy.npz") as data:
        arrays = dict(data)
    meta = json.loads(str(arrays["meta"]))
    assert meta["num_envs"] == 2
    meta["seed"] = 2
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez(run / "policy.npz", **arrays)
    assert compare.main(["--run", str(run), "--episodes", "1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "its policy.npz was trained with seed 2, but the config.yaml beside it says" in err
    meta.update(seed=json.loads(str(np.load(tiny_run + "/policy.npz")["meta"]))["seed"],
                num_envs=3)
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez(run / "policy.npz", **arrays)
    assert compare.main(["--run", str(run), "--episodes", "1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "its policy.npz was trained with num_envs 3, but the config.yaml beside it says 2" in err
    named = tmp_path / "results.md"
    shutil.copytree(tiny_run, named)
    assert compare.main(["--run", str(named), "--episodes", "1", "--quiet", "--out",
                         str(tmp_path / "cmp")]) == 2
    err = capsys.readouterr().err
    assert "the name 'results.md' is taken by this tool's own OUT/results.md" in err, err
    assert not (tmp_path / "cmp").exists()


def test_compare_names_a_truncated_policy_file(tiny_run, tmp_path, capsys):
    from training import compare

    mine = tmp_path / "cut"
    shutil.copytree(tiny_run, mine)
    (mine / "policy.npz").write_bytes((mine / "policy.npz").read_bytes()[:100])
    assert compare.main(["--run", str(mine), "--episodes", "1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "policy file" in err and "policy.npz: meta must" in err, err


@pytest.mark.parametrize("setting, words", [
    ("torch_threads=100000", "torch_threads must be an integer"),
    ("policy.net_arch=[100000000000]", "policy.net_arch must be a non-empty list"),
    ("ppo.n_steps=99999999999", "ppo.n_steps must be an integer"),
])
def test_huge_training_settings_are_refused_naming_them(setting, words, tmp_path, capsys):
    rc = train_main(["--scenario", "sync", "--out", str(tmp_path / "x"), "--timesteps", "512"]
                    + TINY + ["--set", setting])  # after TINY's, which it would override
    assert rc == 2 and words in capsys.readouterr().err


def test_a_rollout_larger_than_the_memory_is_refused_before_training(tmp_path, capsys,
                                                                    monkeypatch):
    pages = {"SC_PAGE_SIZE": 4096, "SC_PHYS_PAGES": 16}  # a machine of 64 KiB
    monkeypatch.setattr(os, "sysconf", lambda name: pages[name])
    rc = train_main(["--scenario", "sync", "--out", str(tmp_path / "x"), "--timesteps", "512"]
                    + TINY)
    err = capsys.readouterr().err
    assert rc == 2 and "the rollout buffer would take" in err and "ppo.n_steps" in err, err
    assert not (tmp_path / "x").exists() or not os.listdir(tmp_path / "x")


def test_a_run_named_like_an_n_agents_folder_is_refused_with_that_count(tiny_run, tmp_path,
                                                                        capsys):
    """out/n<k>/ holds the tables at n_agents = k: a run folder named n<k> would write there too
    (its entry's files beside another run's table), so the two are refused together."""
    from training import compare

    mine = tmp_path / "n6"
    shutil.copytree(tiny_run, mine)
    assert compare.main(["--run", str(mine), "--n-agents", "6", "--episodes", "1", "--quiet",
                         "--out", str(tmp_path / "cmp")]) == 2
    assert "would share its folder with the tables at n_agents = 6" in capsys.readouterr().err
    assert not (tmp_path / "cmp").exists()


def test_a_run_killed_between_checkpoints_keeps_its_segment_up_to_the_last_one(tmp_path,
                                                                              monkeypatch):
    """train_info.json records the segment at each checkpoint (as interrupted there), so a run
    that dies without its Ctrl-C handler (here: the second checkpoint's save fails; a SIGKILL
    alike) keeps its command and steps, and a resume adds its own segment after them."""
    import training.train as tt

    out = tmp_path / "killed"
    real, calls = tt.save_checkpoint, []

    def dies_at_the_second(path, model):
        calls.append(model.num_timesteps)
        if len(calls) == 2:
            raise RuntimeError("killed")
        real(path, model)

    monkeypatch.setattr(tt, "save_checkpoint", dies_at_the_second)
    with pytest.raises(RuntimeError, match="killed"):
        train_main(["--scenario", "sync", "--out", str(out), "--timesteps", "4096",
                    "--override", "max_steps=40"] + TINY)
    monkeypatch.setattr(tt, "save_checkpoint", real)
    info = json.loads((out / "train_info.json").read_text())
    (seg,) = info["segments"]
    assert seg["from_timesteps"] == 0 and seg["to_timesteps"] == calls[0] == info["timesteps"]
    assert seg["interrupted"] is True and "--timesteps 4096" in seg["command"]
    assert train_main(["--scenario", "sync", "--out", str(out), "--resume"] + TINY) == 0
    info = json.loads((out / "train_info.json").read_text())
    first, second = info["segments"]
    assert first == seg and second["from_timesteps"] == calls[0]
    assert second["to_timesteps"] == info["timesteps"] >= 4096 and "interrupted" not in second


def test_overwrite_clears_an_rllib_runs_checkpoint_folders_whole(tiny_run, tmp_path):
    """RLlib saves each checkpoint as a folder of its own files (checkpoints/ts_<N>/,
    checkpoints/final/), nested deeper than SB3's: --overwrite removes them whole, not only the
    file names it knows, so that none is left to mix with the new run's."""
    from baselines.output import releases_out_locks
    from training.run_dir import prepare_out

    run = tmp_path / "rl"
    shutil.copytree(tiny_run, run)
    for tag in ("ts_4096", "final"):
        deep = run / "checkpoints" / tag / "learner_group" / "learner" / "rl_module"
        deep.mkdir(parents=True)
        (deep / "module_state.pkl").write_bytes(b"x")
        (run / "checkpoints" / tag / "rllib_checkpoint.json").write_text("{}")
    before = _files(run)
    with pytest.raises(ValueError, match="not both"):  # refused before anything is deleted
        releases_out_locks(prepare_out)(str(run), resume=True, overwrite=True)
    assert _files(run) == before
    releases_out_locks(prepare_out)(str(run), resume=False, overwrite=True)
    assert os.listdir(run) == []


def test_overwrite_refuses_a_checkpoint_folder_another_run_writes_in_before_removing_any(
        tiny_run, tmp_path):
    """The checkpoint folders go whole, but only once every folder in them is locked: an
    evaluation another process writes into checkpoints/final/eval refuses the overwrite, and
    nothing of the run is deleted."""
    from baselines.output import OutputError, releases_out_locks
    from training.run_dir import prepare_out

    run = tmp_path / "rl"
    shutil.copytree(tiny_run, run)
    (run / "checkpoints" / "ts_4096").mkdir(parents=True)
    busy = run / "checkpoints" / "final" / "eval"
    busy.mkdir(parents=True)
    (busy / "episodes.csv").write_text("seed\n0\n")
    before = _files(run)
    from lock_holder import hold_lock

    holder = hold_lock(busy)
    try:
        with pytest.raises(OutputError, match="eval' is in use by another run"):
            releases_out_locks(prepare_out)(str(run), resume=False, overwrite=True)
        assert _files(run) == before
    finally:
        holder.kill()
        holder.wait()
    releases_out_locks(prepare_out)(str(run), resume=False, overwrite=True)
    assert os.listdir(run) == []


def test_overwrite_names_a_checkpoint_folder_it_cannot_remove(tiny_run, tmp_path, monkeypatch):
    """A checkpoint folder that cannot be removed (a read-only file system; root ignores
    permission bits, so the failure is injected) ends in the tool's OutputError naming it, not
    in a traceback of shutil's."""
    from baselines.output import OutputError, releases_out_locks
    from training.run_dir import prepare_out

    run = tmp_path / "rl"
    shutil.copytree(tiny_run, run)
    (run / "checkpoints" / "final").mkdir(parents=True)

    def refuse(path, *a, **k):
        raise PermissionError(13, "Permission denied", path)

    monkeypatch.setattr(shutil, "rmtree", refuse)
    with pytest.raises(OutputError, match=r"cannot remove .*final.*Permission denied"):
        releases_out_locks(prepare_out)(str(run), resume=False, overwrite=True)
    assert (run / "config.yaml").exists()  # the run's own files stay
