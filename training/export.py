"""SB3 PPO model + ``VecNormalize`` statistics -> one ``policy.npz`` that numpy can run (the
RLlib backend writes the same file through :func:`write_policy_file`).

The SB3 zip stays beside it for resuming and fine-tuning; the npz is what
:func:`training.load_policy` reads, so running a shipped policy needs no torch.
"""
from __future__ import annotations

import io
import json
import os

import numpy as np


def actor_layers(model) -> list:
    """``[(W, b), ...]`` of the actor: ``mlp_extractor.policy_net``'s linear layers, then
    ``action_net``; float32 as torch holds them."""
    import torch

    layers = [m for m in model.policy.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)]
    layers.append(model.policy.action_net)
    return [(m.weight.detach().cpu().numpy().copy(), m.bias.detach().cpu().numpy().copy())
            for m in layers]


def activation_name(model) -> str:
    import torch

    acts = {type(m) for m in model.policy.mlp_extractor.policy_net
            if not isinstance(m, torch.nn.Linear)}
    names = {torch.nn.Tanh: "tanh", torch.nn.ReLU: "relu"}
    if len(acts) != 1 or next(iter(acts)) not in names:
        raise ValueError(f"export: only tanh or relu MLPs export, got {acts}")
    return names[next(iter(acts))]


def export_policy(model, vec_normalize, meta: dict, path: str, overwrite: bool = False) -> str:
    """Write the actor of ``model`` and the observation statistics of ``vec_normalize`` (a
    ``VecNormalize`` or ``None``) with ``meta`` to ``path``; refuses to replace a file unless
    ``overwrite``."""
    norm = None
    if vec_normalize is not None and vec_normalize.norm_obs:
        norm = {"mean": vec_normalize.obs_rms.mean, "var": vec_normalize.obs_rms.var,
                "clip": vec_normalize.clip_obs, "epsilon": vec_normalize.epsilon}
    return write_policy_file(path, actor_layers(model), norm, activation_name(model), meta,
                             overwrite=overwrite)


def write_policy_file(path: str, layers: list, norm: dict | None, activation: str, meta: dict,
                      overwrite: bool = False) -> str:
    """``policy.npz`` from an actor's ``layers`` (``[(W, b), ...]``, the last giving the mean
    action), the observation map ``clip((obs - mean) / sqrt(var + epsilon), +-clip)`` (``norm``
    with those keys, or ``None`` for none), the hidden ``activation`` and ``meta``; any backend's
    exporter ends here. Refuses what :func:`check_policy_path` refuses."""
    check_policy_path(path, overwrite)
    arrays = {}
    for k, (W, b) in enumerate(layers):
        arrays[f"w{k}"] = W
        arrays[f"b{k}"] = b
    D = arrays["w0"].shape[1]
    if norm is not None:
        arrays.update(obs_mean=np.asarray(norm["mean"], dtype=np.float64),
                      obs_var=np.asarray(norm["var"], dtype=np.float64),
                      clip_obs=np.float64(norm["clip"]),
                      epsilon=np.float64(norm["epsilon"]), norm_obs=np.bool_(True))
    else:
        arrays.update(obs_mean=np.zeros(D), obs_var=np.ones(D), clip_obs=np.float64(np.inf),
                      epsilon=np.float64(0.0), norm_obs=np.bool_(False))
    arrays["activation"] = np.str_(activation)
    arrays["meta"] = np.str_(json.dumps(meta, sort_keys=True))
    from baselines.output import write_atomic

    buf = io.BytesIO()
    np.savez(buf, **arrays)
    try:
        write_atomic(path, buf.getvalue())  # a reader never sees half a file; no temp file stays
    except OSError as err:  # named by the user's path, not the temp file's
        raise OSError(err.errno, f"export: cannot write {path!r}: {err.strerror or err}") \
            from None
    return path


def check_policy_path(path: str, overwrite: bool = False) -> None:
    """Refuse ``path`` as a policy file to write: a directory (even with ``overwrite``), a file
    unless ``overwrite``, or a path whose folder does not exist."""
    if os.path.isdir(path):
        raise ValueError(f"export: {path!r} is a directory; give the policy file's path "
                         f"(e.g. {os.path.join(path, 'policy.npz')!r})")
    if os.path.lexists(path) and not overwrite:
        raise FileExistsError(f"export: {path!r} exists; pass overwrite=True (--overwrite) to "
                              f"replace it")
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise FileNotFoundError(f"export: the folder of {path!r} does not exist "
                                f"({folder!r})")


def export_checkpoint(run: str, out: str, steps: int | None = None,
                      overwrite: bool = False) -> str:
    """``policy.npz`` at ``out`` from run folder ``run``'s checkpoint at ``steps`` agent-steps
    (default: the newest), e.g. of a run stopped before its end."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from .config import load_run_config
    from .run_dir import latest_checkpoint
    from .train import policy_meta
    from .vec_env import make_vec_env

    check_policy_path(out, overwrite)  # before any work
    cfg = load_run_config(os.path.join(run, "config.yaml"))
    if steps is None:
        found = latest_checkpoint(run)
        if found is None:
            raise FileNotFoundError(f"export: {run!r} has no checkpoint")
        steps, model_path, norm_path = found
    else:
        model_path = os.path.join(run, "checkpoints", f"model_{steps}.zip")
        norm_path = os.path.join(run, "checkpoints", f"vecnormalize_{steps}.pkl")
        if not (os.path.exists(model_path) and os.path.exists(norm_path)):
            raise FileNotFoundError(f"export: no checkpoint at {steps} agent-steps in {run!r}")
    venv = make_vec_env(cfg["scenario"], 1, seed=cfg["seed"], **cfg["overrides"])
    try:
        norm = VecNormalize.load(norm_path, venv)
        model = PPO.load(model_path, device="cpu")
    # a damaged file: pickle, zip and torch each raise their own kind of error
    except Exception as err:  # noqa: BLE001
        raise ValueError(f"export: the checkpoint at {steps} agent-steps in {run!r} cannot be "
                         f"read ({type(err).__name__}: {err})") from None
    return export_policy(model, norm, policy_meta(cfg, venv, steps), out, overwrite=overwrite)


def main(argv=None) -> int:
    import argparse
    import sys

    p = argparse.ArgumentParser(prog="python -m training.export",
                                description="Export a training run's checkpoint to policy.npz")
    p.add_argument("run", help="a training output folder (python -m training.train --out)")
    p.add_argument("--steps", type=int, default=None, help="checkpoint (default: the newest)")
    p.add_argument("--out", required=True, help="the policy.npz to write")
    p.add_argument("--overwrite", action="store_true")
    args = p.parse_args(argv)
    try:
        path = export_checkpoint(args.run, args.out, args.steps, overwrite=args.overwrite)
    except (OSError, KeyError, ValueError) as err:
        text = err.args[0] if isinstance(err, KeyError) else \
            err.strerror if isinstance(err, OSError) and err.strerror else err
        print(f"error: {text}", file=sys.stderr)
        return 2
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    import sys

    from baselines.cli import run_main

    sys.exit(run_main(main))
