"""Train a shared policy with RLlib PPO on the batched core (``python -m training.train --backend
rllib``), locally or on a Ray cluster.

The same YAML configs as the SB3 backend (:mod:`training.config`), translated where RLlib has
the setting (:func:`translate`; what does not translate is refused, or, for reward
normalisation, named in ``train_info.json``). Each env runner samples the Gymnasium vector env
:mod:`training.gym_vec` (``num_envs / env_runners`` simulated envs, one slot per body); runner
``w`` (1, 2, ...) trains from the env seeds ``seed + (w - 1) * E + e``, disjoint across runners.
Observations are normalised by RLlib's ``MeanStdFilter`` connector (``vec_normalize.norm_obs``,
``clip_obs``).

``--out`` receives, as training goes: ``config.yaml`` (as run), ``curve.csv`` (the SB3 backend's
columns: SPEC 7 figures of the episodes finished in each iteration), ``checkpoints/ts_<N>/``
(RLlib's checkpoint, with its own ``policy.npz``) every ``checkpoint_every`` agent-steps; at the
end the torch-free ``policy.npz`` (the actor MLP and the filter's statistics in
:mod:`training.export`'s format, so :func:`training.load_policy`, the harness and
``training.compare`` read it as they read an SB3 policy), ``checkpoints/final/``,
``train_info.json`` and, with ``eval_seeds``, ``eval.json``.
"""
from __future__ import annotations

import csv
import json
import math
import os
import platform
import sys
import time

import gymnasium as gym
import numpy as np

from baselines.output import releases_out_locks

from .config import dump, load_config, parse_value

ENV_NAME = "rigid_body_sync_gym_vec"
#: RLlib's MeanStdFilter divides by ``std + 1e-8`` (ray.rllib.utils.filter, SMALL_NUMBER)
FILTER_EPS = 1e-8


def translate(cfg: dict, env_runners: int, n_agents: int) -> dict:
    """The RLlib PPO settings of the training config ``cfg``: ``{"environment": {...},
    "env_runners": {...},
    "training": {...}, "model": {...}, "filter": {...} or None, "not_translated": [...]}``.
    ``ValueError`` naming the setting if it has no RLlib counterpart."""
    if isinstance(env_runners, bool) or not isinstance(env_runners, int) or env_runners < 1:
        raise ValueError(f"--env-runners must be an integer >= 1, got {env_runners!r}")
    E = cfg["num_envs"]
    if E % env_runners:
        raise ValueError(f"num_envs ({E}) must be a multiple of --env-runners ({env_runners}): "
                         f"each runner steps num_envs / env_runners envs")
    ppo, pol, vn = cfg["ppo"], cfg["policy"], cfg["vec_normalize"]
    if ppo["target_kl"] is not None:
        raise ValueError(f"ppo.target_kl ({ppo['target_kl']}) has no RLlib counterpart (SB3 "
                         f"stops the epochs early; RLlib's kl_target adapts a KL penalty); set "
                         f"it to null for --backend rllib")
    lr = ppo["learning_rate"]
    if isinstance(lr, str):  # 'linear:<start>': RLlib's piecewise-linear schedule to 0
        lr = [[0, float(parse_value(lr[7:]))], [cfg["timesteps"], 0.0]]
    slots = E // env_runners * n_agents
    training = {"lr": lr, "gamma": ppo["gamma"], "lambda_": ppo["gae_lambda"],
                "clip_param": ppo["clip_range"], "entropy_coeff": ppo["ent_coef"],
                "vf_loss_coeff": ppo["vf_coef"], "grad_clip": ppo["max_grad_norm"],
                "grad_clip_by": "global_norm", "num_epochs": ppo["n_epochs"],
                "minibatch_size": ppo["batch_size"],
                "train_batch_size_per_learner": ppo["n_steps"] * E * n_agents,
                # SB3's PPO has neither a KL penalty nor a clipped value loss
                "use_kl_loss": False, "vf_clip_param": float("inf")}
    runners = {"num_env_runners": env_runners, "num_envs_per_env_runner": slots,
               "rollout_fragment_length": ppo["n_steps"],
               "gym_env_vectorize_mode": "vector_entry_point"}
    # the core clips actions to the space's [-1, 1] itself; RLlib's per-slot unsquash-and-clip
    # connector would only cost sampling time
    environment = {"normalize_actions": False, "clip_actions": False}
    model = {"fcnet_hiddens": list(pol["net_arch"]), "fcnet_activation": pol["activation"],
             "vf_share_layers": False, "free_log_std": True}
    flt = {"clip_by_value": float(vn["clip_obs"])} if vn["norm_obs"] else None
    skipped = []
    if vn["norm_reward"]:
        skipped.append("vec_normalize.norm_reward (RLlib has no reward normaliser; rewards "
                       "train unscaled)")
    return {"environment": environment, "env_runners": runners, "training": training,
            "model": model, "filter": flt, "not_translated": skipped}


def env_creator(env_config: dict):
    """RLlib's env creator: the Gymnasium vector env of one runner (``num_envs`` slots)."""
    from .gym_vec import make_gym_vec_env
    from .train import action_filter

    cfg = env_config["cfg"]
    n = env_config["n_agents"]
    env = make_gym_vec_env(cfg["scenario"], env_config["num_envs"] // n,
                           seed=cfg["seed"], threads=cfg["env_threads"], **cfg["overrides"])
    env.action_filter = action_filter(cfg, env)
    return RunnerSeeds(env, cfg["seed"])


class RunnerSeeds(gym.vector.VectorWrapper):
    """RLlib resets runner ``w``'s env with ``seed + w``; as a vector env seed that would share
    streams between runners (runner 1's env 1 is runner 2's env 0), so it becomes
    ``seed + (w - 1) * E``: env ``e`` of runner ``w`` starts from ``seed + (w - 1) * E + e``."""

    def __init__(self, env, base: int):
        super().__init__(env)
        self.base = base

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            w = max(int(seed) - self.base, 1)
            seed = self.base + (w - 1) * self.env.unwrapped.batch_size
        return self.env.reset(seed=seed, options=options)


def build_algo_config(cfg: dict, env_runners: int = 1):
    """The ``PPOConfig`` of the training config ``cfg`` (see :func:`translate`) and the
    translation."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.connectors.env_to_module import MeanStdFilter
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.tune.registry import register_env

    from envs.rigid_body_sync import raw_env

    n = raw_env(cfg["scenario"], **cfg["overrides"]).config.n_agents
    tr = translate(cfg, env_runners, n)
    register_env(ENV_NAME, env_creator)
    flt = tr["filter"]
    algo_cfg = (
        PPOConfig()
        .environment(ENV_NAME, env_config={"cfg": cfg, "n_agents": n}, **tr["environment"])
        .env_runners(**tr["env_runners"],
                     env_to_module_connector=None if flt is None else
                     (lambda env, spaces=None, device=None: MeanStdFilter(**flt)))
        .training(**tr["training"])
        .rl_module(model_config=DefaultModelConfig(**tr["model"]))
        .callbacks(on_episode_end=_on_episode_end)
        .debugging(seed=cfg["seed"])
    )
    return algo_cfg, tr


def _on_episode_end(*, episode, metrics_logger, **kwargs) -> None:
    """SPEC 7 figures of each finished env (slot ``e * n`` carries them) into the results."""
    info = episode.get_infos(-1)
    m = info.get("metrics") if isinstance(info, dict) else None
    if m:
        for key, value in m.items():
            metrics_logger.log_value(("spec7", key), float(value), reduce="item_series")


def actor_layers(module) -> list:
    """``[(W, b), ...]`` of the RLlib PPO module's actor (the actor encoder's linear layers,
    then the pi head's), float32 as torch holds them."""
    import torch

    enc = module.encoder.actor_encoder if hasattr(module.encoder, "actor_encoder") \
        else module.encoder
    mods = list(enc.modules()) + list(module.pi.modules())
    layers = [m for m in mods if isinstance(m, torch.nn.Linear)]
    return [(m.weight.detach().cpu().numpy().copy(), m.bias.detach().cpu().numpy().copy())
            for m in layers]


def filter_stats(algo):
    """``(mean, std, clip)`` of the local env runner's MeanStdFilter, or ``None`` without one."""
    from ray.rllib.connectors.env_to_module import MeanStdFilter

    pipeline = algo.env_runner._env_to_module
    for c in pipeline.connectors:
        if isinstance(c, MeanStdFilter):
            state = c.get_state()
            if len(state) != 1:
                raise ValueError(f"export: one filtered agent expected, got {sorted(state)}")
            (agent,) = state.values()
            from ray.rllib.utils.filter import RunningStat

            (rs_state,) = agent["running_stats"]
            rs = RunningStat.from_state(rs_state)
            return (np.asarray(rs.mean, np.float64), np.asarray(rs.std, np.float64),
                    float(agent["clip_by_value"]))
    return None


def export_rllib_policy(algo, meta: dict, path: str, activation: str,
                        overwrite: bool = False) -> str:
    """Write the actor of ``algo``'s policy and its observation filter with ``meta`` to ``path``
    in :mod:`training.export`'s format (the Gaussian's mean is the first ``action_size`` outputs
    of the last layer)."""
    from .export import write_policy_file

    layers = actor_layers(algo.get_module())
    k = meta["action_size"]
    W, b = layers[-1]
    layers[-1] = (W[:k], b[:k])  # free_log_std: the head holds only the means; else [mean, log_std]
    stats = filter_stats(algo)
    norm = None if stats is None else {
        # (x - mean) / (std + 1e-8) as export's (x - mean) / sqrt(var + eps) with eps = 0
        "mean": stats[0], "var": (stats[1] + FILTER_EPS) ** 2, "clip": stats[2], "epsilon": 0.0}
    return write_policy_file(path, layers, norm, activation, meta, overwrite=overwrite)


def _set_log_std(algo, value: float) -> None:
    """Start the free log-std at ``value`` (SB3's ``log_std_init``), on the learner and the env
    runners."""
    import torch

    def fill(learner):
        for mod in learner.module.values():
            with torch.no_grad():
                mod.pi.log_std.fill_(value)

    algo.learner_group.foreach_learner(fill)
    algo.env_runner_group.sync_weights(from_worker_or_learner_group=algo.learner_group,
                                       inference_only=True)


@releases_out_locks
def train(cfg: dict, out: str, *, env_runners: int = 1, ray_address: str | None = None,
          resume: bool = False, overwrite: bool = False, command: str | None = None,
          verbose: bool = True) -> dict:
    """Run the training ``cfg`` with RLlib into ``out``; returns the ``train_info`` dict (see the
    module docstring). ``ray_address``: join that Ray cluster, else a local Ray with
    ``env_runners + 1`` CPUs."""
    from .run_dir import CURVE_FIELDS, prepare_out, write_info
    from .train import _fmt, policy_meta, quick_eval

    if resume:
        raise ValueError("--resume is not supported with --backend rllib yet; start a new --out")
    prepare_out(out, resume=False, overwrite=overwrite)
    dump(cfg, os.path.join(out, "config.yaml"))
    import torch

    torch.set_num_threads(cfg["torch_threads"])
    algo_cfg, tr = build_algo_config(cfg, env_runners)
    for item in tr["not_translated"]:
        print(f"[rllib] not translated: {item}", file=sys.stderr, flush=True)
    from baselines.parallel import connect

    connect(ray_address, env_runners + 1)
    algo = algo_cfg.build_algo()
    _set_log_std(algo, cfg["policy"]["log_std_init"])
    from .gym_vec import make_gym_vec_env

    probe = make_gym_vec_env(cfg["scenario"], 1, **cfg["overrides"])  # layout, action size
    curve = os.path.join(out, "curve.csv")
    with open(curve, "w", newline="") as f:
        csv.writer(f).writerow(CURVE_FIELDS)
    t0 = time.time()
    steps, last = 0, (t0, 0)
    next_ckpt = cfg["checkpoint_every"] or None
    stopped_by_time = False

    def save(tag: str, steps: int) -> str:
        folder = os.path.join(out, "checkpoints", tag)
        algo.save_to_path(os.path.abspath(folder))  # RLlib reads a relative path as a bad URI
        export_rllib_policy(algo, policy_meta(cfg, probe, steps),
                            os.path.join(folder, "policy.npz"), cfg["policy"]["activation"])
        return folder

    while steps < cfg["timesteps"]:
        result = algo.train()
        runners = result.get("env_runners", {})
        steps = int(runners.get("num_env_steps_sampled_lifetime", 0))
        now = time.time()
        row = {"timesteps": steps, "wall_s": round(now - t0, 2),
               "agent_steps_per_s": round((steps - last[1]) / max(now - last[0], 1e-9))}
        last = (now, steps)
        spec = runners.get("spec7", {})
        eps = _series(spec.get("success"))
        row["episodes"] = len(eps)
        if eps:
            def med(key):
                x = [v for v in _series(spec.get(key)) if math.isfinite(v)]
                return float(np.median(x)) if x else float("nan")

            def low(key):  # NaN where nothing can be hit
                x = [v for v in _series(spec.get(key)) if math.isfinite(v)]
                return float(min(x)) if x else float("nan")

            row.update(success_rate=float(np.mean(eps)),
                       collision_rate=float(np.mean(_series(spec.get("collided")))),
                       e_p_median=med("e_p"), e_R_median=med("e_R"),
                       min_clearance_min=low("min_clearance"),
                       first_sync_time_median=med("first_sync_time"))
        ret = runners.get("episode_return_mean")
        row["return_mean"] = None if ret is None else float(ret)
        with open(curve, "a", newline="") as f:
            csv.writer(f).writerow([_fmt(row.get(k)) for k in CURVE_FIELDS])
        if verbose:
            sr = row.get("success_rate")
            done = "no episode ended yet" if sr is None or not math.isfinite(sr) else \
                f"success {sr:.2f}"
            print(f"[rllib] {steps} agent-steps, {row['agent_steps_per_s']} /s, {done}",
                  flush=True)
        if next_ckpt is not None and steps >= next_ckpt:
            save(f"ts_{steps}", steps)
            next_ckpt = (steps // cfg["checkpoint_every"] + 1) * cfg["checkpoint_every"]
        if cfg["max_minutes"] is not None and now - t0 >= 60.0 * cfg["max_minutes"]:
            stopped_by_time = True
            break
    wall = time.time() - t0
    save("final", steps)
    export_rllib_policy(algo, policy_meta(cfg, probe, steps), os.path.join(out, "policy.npz"),
                        cfg["policy"]["activation"], overwrite=True)
    info = _train_info(cfg, command, steps, wall, env_runners, ray_address, tr)
    info["stopped_by_max_minutes"] = stopped_by_time
    write_info(out, info)
    algo.stop()
    probe.close()
    if cfg["eval_seeds"]:
        info["eval"] = quick_eval(cfg, out)
        write_info(out, info)
    return info


def _series(x) -> list:
    """An ``item_series`` result as a flat list of floats."""
    if x is None:
        return []
    if isinstance(x, (list, tuple, np.ndarray)):
        return [float(v) for v in np.ravel(np.asarray(x, dtype=float))]
    return [float(x)]


def _train_info(cfg, command, steps, wall, env_runners, ray_address, tr) -> dict:
    import numba
    import ray
    import torch

    return {"name": cfg["name"], "scenario": cfg["scenario"], "backend": "rllib",
            "timesteps": int(steps), "wall_s": round(wall, 1),
            "segments": [{"command": command, "from_timesteps": 0, "to_timesteps": int(steps),
                          "wall_s": round(wall, 1),
                          "agent_steps_per_s": round(steps / max(wall, 1e-9)),
                          "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")}],
            "rllib": {"env_runners": env_runners, "ray_address": ray_address,
                      "settings": json.loads(json.dumps(tr, default=str))},
            "versions": {"python": platform.python_version(), "torch": torch.__version__,
                         "ray": ray.__version__, "numpy": np.__version__,
                         "numba": numba.__version__},
            "machine": {"cpus": os.cpu_count(), "platform": platform.platform()},
            "torch_threads": cfg["torch_threads"]}


__all__ = ["train", "translate", "build_algo_config", "export_rllib_policy", "load_config"]
