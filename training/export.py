"""SB3 PPO model + ``VecNormalize`` statistics -> one ``policy.npz`` that numpy can run.

The SB3 zip stays beside it for resuming and fine-tuning; the npz is what
:func:`training.load_policy` reads, so running a shipped policy needs no torch.
"""
from __future__ import annotations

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
    if os.path.exists(path) and not overwrite:
        raise FileExistsError(f"export: {path} exists; pass overwrite=True to replace it")
    arrays = {}
    for k, (W, b) in enumerate(actor_layers(model)):
        arrays[f"w{k}"] = W
        arrays[f"b{k}"] = b
    D = arrays["w0"].shape[1]
    if vec_normalize is not None and vec_normalize.norm_obs:
        arrays.update(obs_mean=vec_normalize.obs_rms.mean.astype(np.float64),
                      obs_var=vec_normalize.obs_rms.var.astype(np.float64),
                      clip_obs=np.float64(vec_normalize.clip_obs),
                      epsilon=np.float64(vec_normalize.epsilon), norm_obs=np.bool_(True))
    else:
        arrays.update(obs_mean=np.zeros(D), obs_var=np.ones(D), clip_obs=np.float64(np.inf),
                      epsilon=np.float64(0.0), norm_obs=np.bool_(False))
    arrays["activation"] = np.str_(activation_name(model))
    arrays["meta"] = np.str_(json.dumps(meta, sort_keys=True))
    tmp = path + ".tmp.npz"
    np.savez(tmp, **arrays)
    os.replace(tmp, path)  # a reader never sees half a file
    return path
