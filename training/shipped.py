"""The trained policies kept in the repository, ``training/policies/<name>/``.

Each folder holds ``policy.npz`` (the numpy actor, :mod:`training.policy`), ``config.yaml`` (the
training config as run), ``curve.csv`` (learning curve), ``train_info.json`` (command, wall time,
versions), ``eval.json`` (the post-training check), and ``model.zip`` + ``vecnormalize.pkl`` (SB3,
for resuming or fine-tuning). Reading the registry needs numpy only.
"""
from __future__ import annotations

import json
import os

import numpy as np

POLICY_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "policies")


def _meta(path: str) -> dict:
    with np.load(path, allow_pickle=False) as data:
        return json.loads(str(data["meta"]))


def shipped_policies() -> dict:
    """``{name: (scenario, overrides, path, baseline_name)}`` of every shipped policy, sorted by
    name; ``path`` is the folder (``training.load_policy`` takes it), ``overrides`` the config
    fields applied to the scenario preset (e.g. ``{"constraints": 2}``), ``baseline_name`` the
    scripted policy it is compared with."""
    out = {}
    if not os.path.isdir(POLICY_DIR):
        return out
    for name in sorted(os.listdir(POLICY_DIR)):
        folder = os.path.join(POLICY_DIR, name)
        path = os.path.join(folder, "policy.npz")
        if os.path.isfile(path):
            meta = _meta(path)
            out[name] = (meta["scenario"], dict(meta["overrides"]), folder, meta["baseline"])
    return out


def shipped_meta(name: str) -> dict:
    """The whole ``meta`` record of shipped policy ``name`` (``KeyError`` naming the known
    ones)."""
    policies = shipped_policies()
    if name not in policies:
        raise KeyError(f"no shipped policy {name!r}; shipped: {sorted(policies)}")
    return _meta(os.path.join(policies[name][2], "policy.npz"))
