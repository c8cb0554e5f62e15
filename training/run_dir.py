"""A training run's folder (``python -m training.train --out DIR``): what the tool writes there,
how ``--overwrite`` clears it and ``--resume`` checks it, and the run's records (checkpoints,
``train_info.json``, the learning curve's rows). :mod:`training.train` trains; this module
keeps its folder.

- :func:`prepare_out` checks ``--out`` before any work (:data:`OUTPUTS`: all that
  ``--overwrite`` may clear).
- :func:`resumed_config`, :func:`refuse_given_changes`: what a resume runs, and which given
  settings it refuses (only :data:`RESUME_MAY_CHANGE` may change).
- :func:`check_run_records`, :func:`_rewind_curve`: a resume's records, checked before it
  changes anything, and the curve cut back to its checkpoint.
- :func:`save_checkpoint`, :func:`latest_checkpoint`: checkpoints, each file renamed into place.
- :func:`write_info`, :func:`_train_info`, :func:`_read_info`: ``train_info.json``.
"""
from __future__ import annotations

import json
import os
import platform
import re
import time

import numpy as np

from .config import RULES, RUN_MARK, load_run_config, written_by_training

#: what this tool writes into --out (all that --overwrite may clear)
OUTPUTS = ("config.yaml", "curve.csv", "curve_discarded.csv", "tb", "checkpoints", "model.zip",
           "vecnormalize.pkl", "policy.npz", "train_info.json", "eval.json")
#: the file names under those (checkpoints/, tb/) that --overwrite deletes
_OUTPUT_PATTERNS = tuple(o for o in OUTPUTS if "." in o) + (
    "model_*.zip", "vecnormalize_*.pkl", "events.out.tfevents.*", "*.tmp")
CURVE_FIELDS = ("timesteps", "wall_s", "episodes", "success_rate", "collision_rate",
                "e_p_median", "e_R_median", "min_clearance_min", "first_sync_time_median",
                "return_mean", "agent_steps_per_s")


def prepare_out(out: str, *, resume: bool, overwrite: bool) -> None:
    """Check ``out`` before any work (:func:`baselines.output.prepare_out_dir`): a directory
    (created), empty, unless ``resume`` (must hold a run) or ``overwrite`` (this tool's files
    in it are removed; a folder holding anything else is refused)."""
    from baselines.output import OutputError, prepare_out_dir, remove_trees

    if overwrite and resume:  # before anything below deletes
        raise OutputError("give overwrite (--overwrite) or resume (--resume), not both")
    if resume and not overwrite and not os.path.exists(os.path.join(out, "config.yaml")):
        raise ValueError(f"--resume: {out!r} holds no training run (no config.yaml)")
    if overwrite and os.path.isdir(out) and os.listdir(out):
        foreign = [p for p in sorted(os.listdir(out)) if p not in OUTPUTS]
        if foreign:
            raise ValueError(f"--overwrite: {out!r} holds files this tool did not write "
                             f"({', '.join(foreign[:5])}); choose another --out")
        # files named like a run's are a run's only if its config.yaml is one this tool wrote
        if not written_by_training(os.path.join(out, "config.yaml")):
            raise ValueError(f"--overwrite: {out!r} holds no run this tool wrote (no config.yaml "
                             f"beginning {RUN_MARK!r}), so its files may be yours; choose "
                             "another --out, or remove them yourself")
        # an RLlib run's checkpoints are folders of RLlib's own files, at any depth: each goes
        # whole (the patterns below know only SB3's)
        prepare_out_dir(out, resume=True)  # writable and locked, before anything goes
        folder = os.path.join(out, "checkpoints")
        doomed = []
        if os.path.isdir(folder) and not os.path.islink(folder):
            doomed = [e.path for e in os.scandir(folder) if e.is_dir(follow_symlinks=False) and (
                re.fullmatch(r"ts_[0-9]+", e.name) or e.name == "final")]
        remove_trees(doomed)  # every folder locked before any goes: another run in one refuses
    prepare_out_dir(out, overwrite=overwrite, resume=resume, patterns=_OUTPUT_PATTERNS, depth=2)


#: the settings a --resume may give anew; every other one is the run's (its config.yaml): the
#: model, the normaliser and the envs' streams are the run's
RESUME_MAY_CHANGE = ("timesteps", "max_minutes", "torch_threads", "env_threads")
_MISSING = object()


def resumed_config(saved: dict, cfg: dict, given=None) -> dict:
    """The config a resume runs: the run's ``saved`` one, with the settings of
    :data:`RESUME_MAY_CHANGE` that ``given`` names (dotted keys; ``None``: every setting)
    taken from ``cfg``. ``ValueError`` naming every other given setting (and the scenario)
    whose value in ``cfg`` differs from the run's: it would be ignored."""
    keys = set(RULES) | {"overrides"} if given is None else set(given) | {"scenario"}
    _refuse_changes(saved, cfg, keys)
    out = dict(saved)
    for key in RESUME_MAY_CHANGE:
        if given is None or key in given:
            out[key] = cfg[key]
    return out


def refuse_given_changes(out: str, given_values: dict, given: list) -> None:
    """Before the command line's config is validated: ``ValueError`` naming every setting of
    ``given`` (dotted keys, values in ``given_values``, nested) that differs from the run's in
    ``out`` (none there: nothing to check). A changed setting is refused on a resume anyway, and
    its own rule could fail first with a message about something else (``--seed 1`` below the
    run's ``eval_seeds``)."""
    path = os.path.join(out, "config.yaml")
    if os.path.exists(path):
        # a misspelt key is left to the validation after, which names the closest one
        known = {k for k in given if k in RULES or k.startswith("overrides.")}
        _refuse_changes(load_run_config(path), given_values, known)


def _refuse_changes(saved: dict, cfg: dict, keys) -> None:
    """``ValueError`` naming each of ``keys`` but :data:`RESUME_MAY_CHANGE` whose value in
    ``cfg`` differs from the run's ``saved`` one."""
    differ = []
    for key in sorted(set(keys) - set(RESUME_MAY_CHANGE)):
        new, old = _at(cfg, key), _at(saved, key)
        if new is not old and not (new is not _MISSING and old is not _MISSING and new == old):
            shown = "unset" if old is _MISSING else repr(old)
            differ.append(f"{key} {'unset' if new is _MISSING else repr(new)} (the run: {shown})")
    if differ:
        raise ValueError(f"--resume continues the run as its config.yaml says; given settings "
                         f"differ from it: {'; '.join(differ)}. Drop them (only "
                         f"{', '.join(RESUME_MAY_CHANGE)} may change), or start a new run in "
                         "another --out")


def _at(cfg: dict, key: str):
    """The value of the dotted ``key`` in ``cfg``, or :data:`_MISSING`."""
    node = cfg
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return _MISSING
        node = node[part]
    return node


def given_keys(sets: dict, overrides: dict, top: dict) -> list:
    """The dotted keys a command line sets: ``--set`` (nested ``sets``), ``--override``
    (``overrides.<field>``) and the top-level flags of ``top`` that are not ``None``."""
    keys = []

    def walk(d, prefix):
        for k, v in d.items():
            key = prefix + k
            if key == "overrides" and isinstance(v, dict):  # --set overrides.<field>=...
                keys.extend(f"overrides.{f}" for f in v)
            elif isinstance(v, dict):
                walk(v, key + ".")
            else:
                keys.append(key)

    walk(sets, "")
    return keys + [f"overrides.{k}" for k in overrides] + [k for k, v in top.items()
                                                           if v is not None]


def _rewind_curve(out: str, steps: int) -> float:
    """Before a resume from the checkpoint at ``steps``: the rows of ``curve.csv`` beyond it (a
    stretch of training the checkpoint does not hold, done again now) move to the end of
    ``curve_discarded.csv``, so the curve does not fold back; returns the ``wall_s`` the curve
    goes on from (that of its last row kept)."""
    from baselines.output import append_csv_row, read_csv_rows, write_atomic

    path = os.path.join(out, "curve.csv")
    if not os.path.exists(path):
        return 0.0
    rows = read_csv_rows(path, CURVE_FIELDS)
    keep = [r for r in rows if int(r["timesteps"]) <= steps]
    drop = [r for r in rows if int(r["timesteps"]) > steps]
    for r in drop:
        append_csv_row(os.path.join(out, "curve_discarded.csv"), CURVE_FIELDS, r)
    if drop:
        text = ",".join(CURVE_FIELDS) + "\n" + "".join(
            ",".join(r[k] for k in CURVE_FIELDS) + "\n" for r in keep)
        write_atomic(path, text)
    return float(keep[-1]["wall_s"]) if keep and keep[-1]["wall_s"] else 0.0


def check_run_records(out: str) -> None:
    """Before a resume changes anything in ``out``: ``ValueError`` naming the file (and the row)
    if the run's ``train_info.json`` or ``curve.csv`` cannot be read as this tool writes them
    (a resume adds to both, after training: a damaged one failed only then, with the model files
    already rewritten)."""
    from baselines.output import read_csv_rows

    path = os.path.join(out, "train_info.json")
    if os.path.exists(path):
        try:
            with open(path, encoding="utf-8") as f:
                info = json.load(f)
            ok = isinstance(info, dict) and isinstance(info.get("segments", []), list)
        except (OSError, UnicodeDecodeError, ValueError) as err:
            raise ValueError(f"--resume: {path} cannot be read ({err}); restore it, or start a "
                             "new run in another --out") from None
        if not ok:
            raise ValueError(f"--resume: {path} is not a train_info.json of this tool (a JSON "
                             "object with a list of segments)")
    path = os.path.join(out, "curve.csv")
    if os.path.exists(path):
        for k, row in enumerate(read_csv_rows(path, CURVE_FIELDS)):
            if any(row[f] is None for f in CURVE_FIELDS) or None in row:
                raise ValueError(f"--resume: {path}, row {k + 1}: expected the "
                                 f"{len(CURVE_FIELDS)} fields of its header")
            try:
                int(row["timesteps"])
                float(row["wall_s"] or 0.0)
            except (TypeError, ValueError):
                raise ValueError(f"--resume: {path}, row {k + 1}: timesteps {row['timesteps']!r}"
                                 f" and wall_s {row['wall_s']!r} must be an integer and a "
                                 "number") from None


def latest_checkpoint(out: str):
    """``(steps, model path, vecnormalize path)`` of the newest checkpoint, or ``None``."""
    folder = os.path.join(out, "checkpoints")
    if not os.path.isdir(folder):
        return None
    steps = sorted(int(f[6:-4]) for f in os.listdir(folder)
                   if f.startswith("model_") and f.endswith(".zip") and f[6:-4].isdigit())
    for s in reversed(steps):
        vn = os.path.join(folder, f"vecnormalize_{s}.pkl")
        if os.path.exists(vn):
            return s, os.path.join(folder, f"model_{s}.zip"), vn
    return None


def save_checkpoint(out: str, model) -> int:
    """``out/checkpoints/model_<steps>.zip`` and ``vecnormalize_<steps>.pkl`` of ``model`` at its
    ``num_timesteps`` (returned). Each file under a ``.tmp`` name, then renamed, the model first:
    a checkpoint cut while saving lacks its statistics and is not taken as one."""
    folder = os.path.join(out, "checkpoints")
    os.makedirs(folder, exist_ok=True)
    steps = model.num_timesteps
    for path, obj in ((f"model_{steps}.zip", model),
                      (f"vecnormalize_{steps}.pkl", model.get_vec_normalize_env())):
        path = os.path.join(folder, path)
        obj.save(path + ".tmp")
        os.replace(path + ".tmp", path)
    return steps


def write_info(out: str, info: dict) -> None:
    """``out/train_info.json``, strict JSON: a NaN of its ``eval`` summary (no episode
    synchronized) is ``null`` (:func:`baselines.report.strict_json`)."""
    from baselines.output import write_atomic
    from baselines.report import strict_json

    write_atomic(os.path.join(out, "train_info.json"), strict_json(info, indent=2, default=str))


def _read_info(out: str) -> dict:
    """``out/train_info.json`` as written (checked by :func:`check_run_records`), or ``{}``."""
    path = os.path.join(out, "train_info.json")
    if not os.path.exists(path):
        return {}
    with open(path, encoding="utf-8") as f:
        return json.load(f)


def _train_info(cfg, prev, command, start, end, wall, interrupted=False) -> dict:
    """The run's record: the segments of ``prev`` (its record before this segment) and this
    one, from ``start`` to ``end`` agent-steps in ``wall`` seconds."""
    import numba
    import stable_baselines3
    import torch

    segments = prev.get("segments", []) + [{
        "command": command, "from_timesteps": int(start), "to_timesteps": int(end),
        "wall_s": round(wall, 1), "agent_steps_per_s": round((end - start) / max(wall, 1e-9)),
        "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        **({"interrupted": True} if interrupted else {})}]
    return {"name": cfg["name"], "scenario": cfg["scenario"], "timesteps": int(end),
            "wall_s": round(sum(s["wall_s"] for s in segments), 1), "segments": segments,
            "versions": {"python": platform.python_version(), "torch": torch.__version__,
                         "stable_baselines3": stable_baselines3.__version__,
                         "numpy": np.__version__, "numba": numba.__version__},
            "machine": {"cpus": os.cpu_count(), "platform": platform.platform()},
            "torch_threads": cfg["torch_threads"]}
