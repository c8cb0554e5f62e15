"""Train a shared policy with stable-baselines3 PPO on the batched core, and its CLI.

    python -m training.train --scenario sync --out runs/sync
    python -m training.train --config training/configs/nonholonomic_m2.yaml --out runs/nh2 \\
        [--timesteps N] [--num-envs K] [--seed S] [--override constraints=2] \\
        [--set ppo.learning_rate=1e-4] [--residual avoidance] [--resume | --overwrite]

``--scenario S`` takes the shipped config ``training/configs/S.yaml`` (``--config`` any other).
``--out`` receives, as training goes: ``config.yaml`` (every setting, as run), ``curve.csv`` (the
learning curve: SPEC 7 figures of the episodes finished in each rollout), ``tb/`` (TensorBoard:
SB3's own figures plus ``spec7/success``, ``spec7/e_p``, ``spec7/e_R``, ``spec7/collided``,
``spec7/min_clearance``), ``checkpoints/`` (model and ``VecNormalize`` statistics every
``checkpoint_every`` agent-steps); training stops at ``timesteps`` or, with ``max_minutes``, at
the first rollout after that much wall time; at the end ``model.zip``, ``vecnormalize.pkl``, the
torch-free ``policy.npz`` (:mod:`training.export`), ``train_info.json`` (command, wall time,
throughput, versions) and, with ``eval_seeds``, ``eval.json`` (the harness on seeds
``0 .. eval_seeds - 1``, which training never starts from: env ``e`` trains from
``seeded_rng(seed + e)``, ``seed`` at least ``eval_seeds``). A non-empty ``--out`` is refused
unless ``--resume`` (continue from the newest checkpoint, with the run's own ``config.yaml``,
refused if edited since it was written (:func:`training.config.load_run_config`): only
:data:`training.run_dir.RESUME_MAY_CHANGE` may be given anew, ``--timesteps`` a new target;
curve rows beyond the checkpoint move to ``curve_discarded.csv``; a run already trained to its
target is kept as it is, its ``eval.json`` made again only if missing) or ``--overwrite`` (clear
what this tool wrote there).
Ctrl-C stops training at the next env step (a second one at once) and keeps what was trained: a
checkpoint at that step (the rollout in progress, not yet trained on, is dropped) and its segment
of ``train_info.json`` (marked ``interrupted``), which a ``--resume`` continues; a resume with
nothing left to train writes the final files from the newest checkpoint. The segment is also
recorded at each checkpoint, as interrupted there, so a run killed outright keeps it up to the
checkpoint a resume goes on from. A resume is not the straight run: SB3 seeds the envs again
when it loads the model, so each env's stream of starts begins anew from ``seed + e`` (the same
training seeds, none of the evaluation's), and the rollout cut by the stop is not trained on.
Every setting is checked (:data:`training.config.RULES`, then against the env and this machine,
the rollout buffer's memory included) before ``--out`` is made or cleared.

Timesteps count agent-steps, as SB3 counts slots: one env step of ``n`` bodies is ``n``.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time
import warnings

import numpy as np

from baselines.output import releases_out_locks

from .config import config_path, dump, learning_rate, load_config, load_run_config
from .run_dir import (
    CURVE_FIELDS,
    _read_info,
    _rewind_curve,
    _train_info,
    check_run_records,
    given_keys,
    latest_checkpoint,
    prepare_out,
    refuse_given_changes,
    resumed_config,
    save_checkpoint,
    write_info,
)


def check_env_config(cfg: dict, backend: str = "sb3") -> None:
    """``KeyError``/``ValueError`` naming the key if ``cfg`` does not fit its env or this machine:
    the env config (scenario and overrides), ``env_threads`` (at most numba's thread count), for
    ``backend`` sb3 the rollout buffer's memory (:func:`check_rollout_memory`), and the
    ``residual``/``baseline`` policies and ``safety_filter`` built on the env. Called before
    ``--out`` is made, so a bad setting leaves nothing behind."""
    from envs.core.batch import BatchSim, thread_count
    from envs.scenarios import make_config

    env_cfg = make_config(cfg["scenario"], **cfg["overrides"])
    if backend == "sb3":  # SB3's rollout buffer (RLlib sizes its batches otherwise)
        probe = BatchSim(env_cfg, 1)  # its observation and action sizes (no compile)
        check_rollout_memory(cfg["ppo"]["n_steps"], cfg["num_envs"] * env_cfg.n_agents,
                             probe.layout.size, int(probe.action_model.sizes[0]))
    thread_count(cfg["env_threads"],
                 "training config: env_threads (at most numba.config.NUMBA_NUM_THREADS)")
    if not (cfg["residual"] or cfg["baseline"] or cfg["safety_filter"]):
        return
    import baselines
    from baselines.safety import SafetyFilter
    from envs.rigid_body_sync import raw_env

    env = raw_env(cfg["scenario"], **cfg["overrides"])  # what the policies check themselves on
    for key in ("residual", "baseline", "safety_filter"):
        if not cfg[key]:
            continue
        try:
            if key == "safety_filter":
                SafetyFilter.for_env(env)
            else:
                baselines.make(cfg[key], env)
        except ValueError as err:
            raise ValueError(f"training config: {key} {cfg[key]!r} does not fit scenario "
                             f"{cfg['scenario']!r} with overrides {cfg['overrides']}: {err}"
                             ) from None


def action_filter(cfg: dict, venv):
    """The map from the policy's output to the env's action during training: the residual's
    base action (``residual``) and/or the safety filter (``safety_filter``); ``None`` if
    neither."""
    maps = []
    if cfg["residual"]:
        import baselines

        from .policy import residual_action

        base = baselines.make(cfg["residual"], venv)
        k = venv.action_size
        scale = float(cfg["residual_scale"])

        def residual(obs, padded):
            out = padded.copy()
            out[..., :k] = residual_action(base.act_array(obs)[..., :k], padded[..., :k], scale)
            return out

        maps.append(residual)
    if cfg["safety_filter"]:
        from baselines.safety import SafetyFilter

        maps.append(SafetyFilter.for_env(venv).filter_actions)
    if not maps:
        return None

    def composed(obs, padded):
        for f in maps:
            padded = f(obs, padded)
        return padded

    return composed


def _rollout_progress_bar(rollout: int):
    """SB3's progress bar with the total PPO runs: whole rollouts of ``rollout`` agent-steps
    (``--timesteps 2000`` ran 16,384 under a bar reading 16,384/2,000). The total passed to
    ``learn`` stays the config's: the learning-rate schedule follows it."""
    from stable_baselines3.common import callbacks

    class RolloutProgressBar(callbacks.ProgressBarCallback):
        def _on_training_start(self) -> None:  # SB3's, with the total rounded up
            todo = self.locals["total_timesteps"] - self.model.num_timesteps
            self.pbar = callbacks.tqdm(total=-(-todo // rollout) * rollout)

    return RolloutProgressBar()


class _StopOnCtrlC:
    """Inside: the first Ctrl-C (SIGINT) only asks training to stop (``requested``), which the
    callback does at its next step, where the model and VecNormalize's statistics are whole; a
    second one raises ``KeyboardInterrupt`` at once. Outside the main thread (no signal
    handler), Ctrl-C raises as usual."""

    def __init__(self):
        self.requested = False
        self._before = None

    def __enter__(self):
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            self._before = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __exit__(self, *exc):
        import signal

        if self._before is not None:
            signal.signal(signal.SIGINT, self._before)
        return False


def _make_callback(out: str, checkpoint_every: int, t_start: float, max_minutes=None,
                   wall0: float = 0.0, stop=None, on_checkpoint=None):
    """The training callback (built here: SB3's ``BaseCallback`` needs torch); ``wall_s`` of
    the curve counts from ``wall0`` (a resumed run's wall time so far); ``on_checkpoint(steps)``
    after each checkpoint is saved."""
    from stable_baselines3.common.callbacks import BaseCallback

    class TrainingCallback(BaseCallback):
        """SPEC 7 figures of finished episodes to TensorBoard and ``curve.csv`` at every rollout
        end, and checkpoints every ``checkpoint_every`` agent-steps."""

        def __init__(self):
            super().__init__()
            self.episodes = []
            self.returns = []
            self.next_ckpt = None
            self.stopped_early = False
            self.curve = os.path.join(out, "curve.csv")
            self.last = (time.time(), 0)

        def _on_training_start(self) -> None:
            if checkpoint_every:
                done = self.model.num_timesteps
                self.next_ckpt = (done // checkpoint_every + 1) * checkpoint_every
            if not os.path.exists(self.curve):
                with open(self.curve, "w", newline="") as f:
                    csv.writer(f).writerow(CURVE_FIELDS)
            self.last = (time.time(), self.model.num_timesteps)

        def _on_step(self) -> bool:
            if stop is not None and stop.requested:  # Ctrl-C: stop here, whole
                return False
            if self.stopped_early:
                # set at the last rollout's end, which has been trained on since: SB3 drops
                # only this one step of the new rollout
                return False
            for info in self.locals["infos"]:
                m = info.get("metrics")
                if m is not None:
                    self.episodes.append(m)
                ep = info.get("episode")
                if ep is not None:
                    self.returns.append(ep["r"])
            if self.next_ckpt is not None and self.model.num_timesteps >= self.next_ckpt:
                self.save_checkpoint()
                self.next_ckpt += checkpoint_every
            return True

        def save_checkpoint(self) -> None:
            save_checkpoint(out, self.model)
            if on_checkpoint is not None:
                on_checkpoint(self.model.num_timesteps)

        def _on_rollout_end(self) -> None:
            eps = self.episodes
            now, steps = time.time(), self.model.num_timesteps
            rate = (steps - self.last[1]) / max(now - self.last[0], 1e-9)
            self.last = (now, steps)
            row = {"timesteps": steps, "wall_s": round(wall0 + now - t_start, 2),
                   "episodes": len(eps),
                   "agent_steps_per_s": round(rate)}
            if eps:
                def med(key):
                    x = [e[key] for e in eps if math.isfinite(e[key])]
                    return float(np.median(x)) if x else float("nan")

                def low(key):  # NaN where nothing can be hit
                    x = [e[key] for e in eps if math.isfinite(e[key])]
                    return float(min(x)) if x else float("nan")

                row.update(success_rate=float(np.mean([e["success"] for e in eps])),
                           collision_rate=float(np.mean([e["collided"] for e in eps])),
                           e_p_median=med("e_p"), e_R_median=med("e_R"),
                           min_clearance_min=low("min_clearance"),
                           first_sync_time_median=med("first_sync_time"),
                           return_mean=float(np.mean(self.returns)) if self.returns else None)
                for key, name in (("success_rate", "success"), ("collision_rate", "collided"),
                                  ("e_p_median", "e_p"), ("e_R_median", "e_R"),
                                  ("min_clearance_min", "min_clearance"),
                                  ("first_sync_time_median", "first_sync_time")):
                    if row[key] is not None and math.isfinite(row[key]):
                        self.logger.record(f"spec7/{name}", row[key])
            with open(self.curve, "a", newline="") as f:
                csv.writer(f).writerow([_fmt(row.get(k)) for k in CURVE_FIELDS])
            self.episodes = []
            self.returns = []
            if max_minutes is not None and now - t_start >= 60.0 * max_minutes:
                self.stopped_early = True

    return TrainingCallback()


def _fmt(x):
    if x is None:
        return ""
    if isinstance(x, float):
        return "" if not math.isfinite(x) else f"{x:.6g}"
    return x


def policy_meta(cfg: dict, venv, timesteps: int) -> dict:
    """What :func:`training.load_policy` needs to know of the run (stored in policy.npz)."""
    return {"name": cfg["name"], "scenario": cfg["scenario"], "overrides": cfg["overrides"],
            "layout": venv.obs_layout.as_dict(), "obs_size": int(venv.obs_layout.size),
            "action_size": int(venv.action_size), "residual": cfg["residual"],
            "residual_scale": float(cfg["residual_scale"]) if cfg["residual"] else 0.0,
            "safety_filter": bool(cfg["safety_filter"]), "baseline": cfg["baseline"],
            "timesteps": int(timesteps), "seed": int(cfg["seed"]),
            "num_envs": int(cfg["num_envs"])}  # with seed: the starts it trained on


def check_rollout_memory(n_steps: int, slots: int, obs: int, act: int) -> None:
    """``ValueError`` naming ``ppo.n_steps`` if SB3's rollout buffer for a vec env of ``slots``
    agent slots (``n_steps`` x ``slots`` entries of float32 observation of ``obs`` floats, action
    of ``act``, reward, value, log-probability, return, advantage and episode start) would take
    more than half of this machine's memory: numpy's MemoryError, or the machine swapping,
    otherwise. Part of :func:`check_env_config`, before ``--out`` is touched."""
    need = n_steps * slots * (obs + act + 6) * 4
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):  # no sysconf (Windows): no check
        return
    if need > total // 2:
        raise ValueError(f"training config: ppo.n_steps {n_steps} x {slots} agent slots "
                         f"(num_envs x n_agents): the rollout buffer would take "
                         f"{need / 1e9:,.1f} GB, more than half of this machine's "
                         f"{total / 1e9:,.1f} GB; lower ppo.n_steps or num_envs")


def minibatch_note(n_steps: int, slots: int, batch_size: int, n_agents: int) -> str | None:
    """What SB3's PPO warns about at construction, in this tool's terms, or ``None``: a rollout
    (``n_steps`` x ``slots``, the vec env's agent slots, ``num_envs`` x ``n_agents``) that is not
    a whole number of mini-batches ends each epoch with a shorter one."""
    rollout = n_steps * slots
    if rollout % batch_size == 0:
        return None
    div = max((d for d in range(2, min(batch_size, rollout) + 1) if rollout % d == 0),
              default=None)
    full = rollout // batch_size
    split = (f"each epoch is one mini-batch of {rollout}" if full == 0 else
             f"each epoch takes {full} mini-batch(es) of {batch_size} and one of "
             f"{rollout % batch_size}")
    return (f"note: a rollout is ppo.n_steps {n_steps} x num_envs {slots // n_agents} x n_agents "
            f"{n_agents} = {rollout} agent-steps, not a multiple of ppo.batch_size {batch_size}: "
            f"{split}" + ("" if div is None else
                           f" (--set ppo.batch_size={div}, a factor of {rollout}, avoids this)"))


@releases_out_locks
def train(cfg: dict, out: str, *, resume: bool = False, overwrite: bool = False,
          progress_bar: bool = True, verbose: int = 0, command: str | None = None,
          given=None) -> dict:
    """Run the training ``cfg`` (from :func:`training.config.load_config`) into ``out``;
    returns the ``train_info`` dict (see the module docstring for the files). ``resume``: the
    run's own config, as :func:`resumed_config` makes it of ``cfg`` and ``given`` (the dotted
    keys the caller set; ``None``: all of ``cfg``)."""
    if resume and not overwrite and os.path.exists(os.path.join(out, "config.yaml")):
        # before any change to out: a refused resume leaves the run as it was
        cfg = resumed_config(load_run_config(os.path.join(out, "config.yaml")), cfg, given)
    # (a resumed run's own config: it may come from another machine, env_threads)
    check_env_config(cfg)
    prepare_out(out, resume=resume, overwrite=overwrite)
    if resume:
        check_run_records(out)
        done = finished_run(out, cfg)
        if done is not None:  # trained to its target: keep every file as it is
            return dict(done, kept=True)
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import VecNormalize

    import baselines.evaluate  # noqa: F401  (now: the end of a long run must not meet an edit)

    from .export import export_policy
    from .policy import load_policy  # noqa: F401
    from .vec_env import make_vec_env

    torch.set_num_threads(cfg["torch_threads"])
    venv = make_vec_env(cfg["scenario"], cfg["num_envs"], seed=cfg["seed"],
                        threads=cfg["env_threads"], **cfg["overrides"])
    venv.action_filter = action_filter(cfg, venv)
    ppo = dict(cfg["ppo"])
    ppo["learning_rate"] = learning_rate(ppo["learning_rate"])
    ckpt = latest_checkpoint(out) if resume else None
    if resume and ckpt is None:
        raise ValueError(f"--resume: {out!r} has no checkpoint to resume from")
    wall0 = 0.0
    if ckpt is not None:
        try:
            norm = VecNormalize.load(ckpt[2], venv)
            model = PPO.load(ckpt[1], env=norm, device="cpu")
        # a damaged file: pickle, zip and torch each raise their own kind of error
        except Exception as err:  # noqa: BLE001
            why = str(err)
            # SB3's check of the env's spaces against the model's, and VecNormalize's
            if "spaces do not match" in why or "spaces must have the same shape" in why:
                raise ValueError(
                    f"--resume: the checkpoint at {ckpt[0]} agent-steps does not fit the env "
                    f"that {os.path.join(out, 'config.yaml')} describes ({type(err).__name__}: "
                    f"{err}): that config is not the one the run trained with, and every "
                    "checkpoint of the run would fail alike; put the run's config back, or "
                    "train a new run into another --out") from None
            raise ValueError(f"--resume: the checkpoint at {ckpt[0]} agent-steps cannot be read "
                             f"({type(err).__name__}: {err}); remove {ckpt[1]} and {ckpt[2]} to "
                             "resume from the one before") from None
        wall0 = _rewind_curve(out, model.num_timesteps)
    else:
        norm = VecNormalize(venv, gamma=ppo["gamma"], **cfg["vec_normalize"])
        pol = cfg["policy"]
        policy_kwargs = dict(net_arch=list(pol["net_arch"]), log_std_init=pol["log_std_init"],
                             activation_fn={"tanh": torch.nn.Tanh,
                                            "relu": torch.nn.ReLU}[pol["activation"]])
        note = minibatch_note(ppo["n_steps"], venv.num_envs, ppo["batch_size"], venv.n_agents)
        if note is not None:
            print(note, file=sys.stderr)
        with warnings.catch_warnings():  # SB3's own wording of the note above, once is enough
            warnings.filterwarnings("ignore", message="You have specified a mini-batch size")
            model = PPO("MlpPolicy", norm, seed=cfg["seed"], device="cpu", verbose=verbose,
                        policy_kwargs=policy_kwargs, **ppo)
    if not resume:  # once the model is built: a failure before leaves no run to refuse
        dump(cfg, os.path.join(out, "config.yaml"))
    t0 = time.time()
    start = model.num_timesteps
    remaining = max(cfg["timesteps"] - start, 0)
    stop = _StopOnCtrlC()
    before = _read_info(out)  # the earlier segments, which this one's records add to

    def record(end, interrupted=False):
        return _train_info(cfg, before, command, start, end, time.time() - t0, interrupted)

    # at each checkpoint this segment is recorded as ending there (interrupted), so that a run
    # killed outright keeps it; the end of the segment, or Ctrl-C, replaces the record
    callback = _make_callback(out, cfg["checkpoint_every"], t0, cfg["max_minutes"], wall0, stop,
                              lambda steps: write_info(out, record(steps, interrupted=True)))
    callbacks = [callback, _rollout_progress_bar(model.n_steps * venv.num_envs)] \
        if progress_bar else callback
    try:
        # nothing left (a resume past an interrupted end): no learn, whose env reset would move
        # VecNormalize's statistics; the final files below are written from the checkpoint
        if remaining:
            model.set_logger(configure(os.path.join(out, "tb"), ["tensorboard"]))
            with stop:
                model.learn(total_timesteps=remaining, callback=callbacks, progress_bar=False,
                            reset_num_timesteps=False)
            if stop.requested:
                raise KeyboardInterrupt
    except KeyboardInterrupt:
        # what was trained is kept: a checkpoint now (the rollout in progress, not yet trained
        # on, is dropped by a resume's fresh rollouts), and this segment in train_info.json
        if model.num_timesteps > start:
            save_checkpoint(out, model)
            write_info(out, record(model.num_timesteps, interrupted=True))
        raise
    wall = time.time() - t0
    save_checkpoint(out, model)
    model.save(os.path.join(out, "model.zip"))
    norm.save(os.path.join(out, "vecnormalize.pkl"))
    export_policy(model, norm, policy_meta(cfg, venv, model.num_timesteps),
                  os.path.join(out, "policy.npz"), overwrite=True)
    info = _train_info(cfg, before, command, start, model.num_timesteps, wall)
    info["eval_seeds"] = cfg["eval_seeds"]
    info["stopped_by_max_minutes"] = bool(callback.stopped_early)
    write_info(out, info)  # before the evaluation: a failure there must not lose the record
    venv.close()
    if cfg["eval_seeds"]:
        info["eval"] = quick_eval(cfg, out)
        write_info(out, info)
    return info


def finished_run(out: str, cfg: dict):
    """The ``train_info`` of the run in ``out`` when it is whole and trained to
    ``cfg["timesteps"]`` or beyond (its newest checkpoint is where its last segment, not an
    interrupted one, ended, and its final files are there; ``eval.json`` is made again only if
    it is missing), else ``None``: what a ``--resume`` with nothing left to train returns
    without writing anything."""
    ckpt = latest_checkpoint(out)
    path = os.path.join(out, "train_info.json")
    if ckpt is None or ckpt[0] < cfg["timesteps"] or not os.path.exists(path):
        return None
    try:
        with open(path, encoding="utf-8") as f:
            info = json.load(f)
        last = info["segments"][-1]
    except (OSError, ValueError, KeyError, IndexError, TypeError):
        return None
    if last.get("interrupted") or info.get("timesteps") != ckpt[0] or not all(
            os.path.exists(os.path.join(out, f)) for f in
            ("model.zip", "vecnormalize.pkl", "policy.npz")):
        return None
    if info.get("eval_seeds") and not os.path.exists(os.path.join(out, "eval.json")):
        info["eval"] = quick_eval(cfg, out)
        write_info(out, info)
    return info


def quick_eval(cfg: dict, out: str) -> dict:
    """The harness (:mod:`baselines.evaluate`) on seeds ``0 .. eval_seeds - 1`` with the exported
    numpy policy as it was trained (behind the safety filter if it trained through it); summary
    into ``eval.json``."""
    from baselines.evaluate import evaluate
    from baselines.output import write_atomic
    from baselines.safety import SafetyFilter

    from .policy import load_policy

    def factory(env):
        pol = load_policy(out, env, name=cfg["name"])
        return SafetyFilter(env, pol) if cfg["safety_filter"] else pol

    res = evaluate(cfg["scenario"], factory, range(cfg["eval_seeds"]),
                   overrides=cfg["overrides"], record=False)
    write_atomic(os.path.join(out, "eval.json"), res.to_json())  # whole, or the old one
    return res.summary


# ---------------------------------------------------------------------- CLI
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m training.train", description=__doc__.split(
        "\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--scenario", help="use the shipped config training/configs/SCENARIO.yaml")
    src.add_argument("--config", help="a training config YAML file")
    p.add_argument("--out", required=True, help="output directory (refused if not empty)")
    p.add_argument("--algo", choices=["ppo"], default=None)
    p.add_argument("--timesteps", type=int, default=None,
                   help="total agent-steps (PPO runs whole rollouts: n_steps x num_envs x "
                        "n_agents)")
    p.add_argument("--num-envs", type=int, default=None, help="simulated envs in the batch")
    p.add_argument("--seed", type=int, default=None,
                   help="training seed (env e: seed + e; default 1,000,000, above every "
                        "evaluation seed)")
    p.add_argument("--override", action="append", default=[], metavar="FIELD=VALUE",
                   help="an envs.config field for the env (repeatable)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a training setting, dotted (ppo.learning_rate=1e-4; repeatable)")
    p.add_argument("--residual", default=None, metavar="POLICY",
                   help="learn a correction on top of this scripted policy's action")
    p.add_argument("--safety-filter", action="store_true", default=None,
                   help="train through the safety filter (baselines.safety)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--overwrite", action="store_true", help="replace the run in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--backend", choices=["sb3", "rllib"], default="sb3",
                   help="stable-baselines3 (default) or RLlib (training.rllib_train; the rllib "
                        "extra)")
    p.add_argument("--ray-address", default=None, metavar="ADDR",
                   help="rllib: join this Ray cluster (default: a local Ray)")
    p.add_argument("--env-runners", type=int, default=1, metavar="R",
                   help="rllib: env runners sampling in parallel (default: %(default)s)")
    return p


#: what each backend imports, and the install line that brings it
_TORCH_CPU = "pip install torch --index-url https://download.pytorch.org/whl/cpu"
_EXTRAS = {"sb3": (("torch", "stable_baselines3", "tensorboard", "tqdm", "rich"),
                   f"{_TORCH_CPU} && pip install -e '.[training]'"),
           "rllib": (("torch", "ray"), f"{_TORCH_CPU} && pip install -e '.[rllib]'")}


def missing_extra(backend: str):
    """``None``, or a one-line message naming the module ``backend`` needs and lacks, with the
    install line (a bare ``ModuleNotFoundError`` traceback before)."""
    import importlib.util

    modules, line = _EXTRAS[backend]
    for m in modules:
        if importlib.util.find_spec(m) is None:
            return (f"training with --backend {backend} needs {m!r}, which is not installed; "
                    f"install it with: {line}")
    return None


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    missing = missing_extra(args.backend)
    if missing:
        print(f"error: {missing}", file=sys.stderr)
        return 2
    try:
        from .config import dotted, merge

        path = config_path(args.scenario) if args.scenario is not None else args.config
        overrides = dotted(args.override, "--override")
        top = dict(algo=args.algo, timesteps=args.timesteps, num_envs=args.num_envs,
                   seed=args.seed, residual=args.residual, safety_filter=args.safety_filter)
        given = given_keys(dotted(args.set), overrides, top)
        if args.resume and not args.overwrite and args.backend == "sb3":
            values = merge(dotted(args.set), {"overrides": overrides, **{
                k: v for k, v in top.items() if v is not None}})
            refuse_given_changes(args.out, values, given)
        cfg = load_config(path, sets=args.set, overrides=overrides, **top)
        command = "python -m training.train " + " ".join(sys.argv[1:] if argv is None else argv)
        if args.backend == "rllib":  # (train() checks its own config before it makes --out)
            check_env_config(cfg, args.backend)
            from .rllib_train import train as train_rllib

            info = train_rllib(cfg, args.out, env_runners=args.env_runners,
                               ray_address=args.ray_address, resume=args.resume,
                               overwrite=args.overwrite, command=command)
        elif args.ray_address is not None or args.env_runners != 1:
            raise ValueError("--ray-address and --env-runners need --backend rllib")
        else:
            info = train(cfg, args.out, resume=args.resume, overwrite=args.overwrite,
                         progress_bar=not args.no_progress, command=command, given=given)
    except (KeyError, ValueError, FileNotFoundError, FileExistsError) as err:
        # a KeyError's str() is its message quoted
        print(f"error: {err.args[0] if isinstance(err, KeyError) else err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        ckpt = latest_checkpoint(args.out) if os.path.isdir(args.out) else None
        if ckpt is None:
            again = ("run the same command with --overwrite" if not args.resume and
                     os.path.isdir(args.out) and os.listdir(args.out)
                     else "run the same command again")
            print(f"interrupted before any training step was kept: {args.out} holds no "
                  f"checkpoint to resume from ({again})", file=sys.stderr)
        else:
            print(f"interrupted: what was trained is kept in {args.out} (a checkpoint at "
                  f"{ckpt[0]} agent-steps, the curve; continue with --resume)", file=sys.stderr)
        return 130
    summary = info.get("eval")
    if info.get("kept"):
        print(f"{args.out} is trained to {info['timesteps']} agent-steps already (in "
              f"{info['wall_s']:.0f} s): kept as it is (--timesteps sets a further target)")
    else:
        print(f"trained {info['timesteps']} agent-steps in {info['wall_s']:.0f} s -> {args.out}")
    if summary:
        # a resumed run's own eval_seeds (the rllib backend, which cannot resume, adds none)
        seeds = info.get("eval_seeds", cfg["eval_seeds"])
        ts = summary["time_to_sync_median"]
        sync = f"median time to sync {ts:.3g} s" if ts is not None and math.isfinite(ts) else \
            "no episode synchronized"
        print(f"evaluation on seeds 0..{seeds - 1}: success "
              f"{summary['success_rate']:.0%}, collisions {summary['collision_rate']:.0%}, "
              f"{sync}")
    return 0


if __name__ == "__main__":
    from baselines.cli import run_main

    sys.exit(run_main(main))
