"""The trained policies kept in the repository, ``training/policies/<name>/``.

Each folder holds ``policy.npz`` (the numpy actor, :mod:`training.policy`), ``config.yaml`` (the
training config as run), ``curve.csv`` (learning curve), ``train_info.json`` (command, wall time,
versions), ``eval.json`` (the post-training check), and ``model.zip`` + ``vecnormalize.pkl`` (SB3,
for resuming or fine-tuning). Reading the registry needs numpy only.
"""
from __future__ import annotations

import json
import os
import re
import zipfile
from contextlib import contextmanager

import numpy as np

POLICY_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "policies")
#: training runs of the user's, ``{name: folder}``, listed beside the shipped policies inside
#: :func:`extra_runs`
_RUNS: dict = {}


def _meta(path: str) -> dict:
    """The ``meta`` record of the policy file ``path``; ``PolicyFileError`` naming the file if it
    is no policy file of :mod:`training.export` (damaged, or without a whole record)."""
    from .policy import PolicyFileError

    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as err:
        raise PolicyFileError(path, "meta", "be the JSON record training.export writes",
                              f"{type(err).__name__}: {err}") from None
    missing = [k for k in ("scenario", "overrides", "baseline") if not isinstance(meta, dict)
               or k not in meta]
    if missing:
        raise PolicyFileError(path, "meta", "name the scenario, overrides and baseline",
                              f"a record without {', '.join(missing)}")
    return meta


def shipped_policies() -> dict:
    """``{name: (scenario, overrides, path, baseline_name)}`` of every shipped policy, sorted by
    name; ``path`` is the folder (``training.load_policy`` takes it), ``overrides`` the config
    fields applied to the scenario preset (e.g. ``{"constraints": 2}``), ``baseline_name`` the
    scripted policy it is compared with."""
    out = {}
    folders = [(n, os.path.join(POLICY_DIR, n)) for n in sorted(os.listdir(POLICY_DIR))] \
        if os.path.isdir(POLICY_DIR) else []
    for name, folder in folders + sorted(_RUNS.items()):
        path = os.path.join(folder, "policy.npz")
        if os.path.isfile(path):
            meta = _meta(path)
            out[name] = (meta["scenario"], dict(meta["overrides"]), folder, meta["baseline"])
    return out


def run_folders(folders) -> dict:
    """``{name: folder}`` of training runs (``python -m training.train --out FOLDER``) named by
    their folders' last component; ``ValueError`` naming the folder unless each holds a
    ``policy.npz`` and the ``config.yaml`` it ran with, under a name that is a plain file name,
    not a shipped policy's and not another run's."""
    shipped = shipped_policies()
    runs = {}
    for folder in folders:
        if os.path.abspath(folder) in runs.values():  # the same folder again
            continue
        name = os.path.basename(os.path.abspath(folder))  # ".": the folder's own name
        missing = [f for f in ("policy.npz", "config.yaml")
                   if not os.path.isfile(os.path.join(folder, f))]
        if missing:
            raise ValueError(f"--run {folder!r}: not a training run's folder (no "
                             f"{' or '.join(missing)})")
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]*", name):
            raise ValueError(f"--run {folder!r}: its name {name!r} must be letters, digits, "
                             f"'.', '_' or '-' (it names the run's tables and folder)")
        if name in shipped or name in runs:
            raise ValueError(f"--run {folder!r}: the name {name!r} is taken by "
                             f"{'a shipped policy' if name in shipped else 'another --run'}; "
                             f"rename the folder")
        runs[name] = os.path.abspath(folder)
    return runs


@contextmanager
def extra_runs(runs: dict):
    """:func:`shipped_policies` lists the training ``runs`` (:func:`run_folders`) too, inside."""
    before = dict(_RUNS)
    _RUNS.update(runs)
    try:
        yield
    finally:
        _RUNS.clear()
        _RUNS.update(before)


def shipped_meta(name: str) -> dict:
    """The whole ``meta`` record of shipped policy ``name`` (``KeyError`` naming the known
    ones)."""
    policies = shipped_policies()
    if name not in policies:
        raise KeyError(f"no shipped policy {name!r}; shipped: {sorted(policies)}")
    return _meta(os.path.join(policies[name][2], "policy.npz"))
