"""Learned policies without torch: an exported MLP run in numpy, behind the baselines' API.

``policy.npz`` (written by :mod:`training.export`) holds the actor of an SB3 PPO model (the
layers of ``mlp_extractor.policy_net`` and ``action_net``), the ``VecNormalize`` observation
statistics, and a JSON ``meta`` entry (scenario, overrides, observation layout, action size,
residual). :func:`load_policy` gives a :class:`LearnedPolicy`, a :class:`baselines.base.Policy`
with ``reset()`` / ``act(observations, infos)``, so ``baselines.evaluate`` and the comparison
treat learned and scripted policies alike. The action is the Gaussian's mean (deterministic),
clipped to [-1, 1] as SB3's ``predict`` does; a residual policy adds ``residual_scale`` times it
to its base policy's action and clips again (the same map the training vec env applied).

Loading checks the whole file before anything acts (:func:`read_policy_file`): a file that is
not such an archive, a missing or misshapen array, a layer chain that does not chain or does not
fit the meta's observation and action sizes, a non-finite number, a negative variance or a bad
``meta`` raises one :class:`PolicyFileError` (a ``ValueError``) naming the file and the entry.
"""
from __future__ import annotations

import json
import math
import numbers
import re
import zipfile

import numpy as np
from numba import njit

import baselines
from baselines.base import Policy, PolicyInputError
from envs.core.layout import ObservationLayout

#: the hidden layers' activations, by their code in :func:`_dense`
_ACTIVATIONS = {"tanh": 1, "relu": 2}


@njit(cache=True, nogil=True)
def _dense(x, WT, b, activation):
    """``act(x @ WT + b)`` for rows ``x`` (m, k), ``WT`` (k, o): each output's sum in input
    order, then ``+ b``, then ``tanh`` (1, libm's) or ``max(0, .)`` (2) or nothing (0). Written
    out rather than numpy's ``@``: BLAS picks its kernel by CPU (OpenBLAS's SkylakeX and Haswell
    kernels round the sums differently, and numpy's tanh differs by SIMD level), which moved the
    filtered crowd policy's median time to sync from 5.75 to 5.85 s between two machines; these
    sums give the same bits on any CPU."""
    m, k = x.shape
    o = WT.shape[1]
    out = np.empty((m, o))
    for r in range(m):
        for j in range(o):
            out[r, j] = 0.0
        for i in range(k):  # the chains run side by side over j, each in order of i
            xi = x[r, i]
            for j in range(o):
                out[r, j] += xi * WT[i, j]
        for j in range(o):
            y = out[r, j] + b[j]
            if activation == 1:
                y = math.tanh(y)
            elif activation == 2:
                y = y if y > 0.0 else 0.0
            out[r, j] = y
    return out

#: the arrays of a policy file besides the layers ``w0, b0, ..., wK, bK``
FIXED_ARRAYS = ("obs_mean", "obs_var", "clip_obs", "epsilon", "norm_obs", "activation", "meta")
#: the ``meta`` keys :class:`LearnedPolicy` reads (:func:`read_policy_file` checks those present)
META_KEYS = ("scenario", "overrides", "layout", "obs_size", "action_size", "residual",
             "residual_scale")


class MLP:
    """The exported actor: ``obs -> clip(mean action, -1, 1)`` in float64, from the arrays of a
    policy file that :func:`read_policy_file` has checked; the same bits on any CPU
    (:func:`_dense`)."""

    def __init__(self, data):
        self.weights = [(np.asarray(data[f"w{k}"], dtype=np.float64),
                         np.asarray(data[f"b{k}"], dtype=np.float64))
                        for k in range(_n_layers(data))]
        self._layers = [(np.ascontiguousarray(W.T), np.ascontiguousarray(b))
                        for W, b in self.weights]
        self.activation = str(data["activation"])
        self.norm_obs = bool(data["norm_obs"])
        self.obs_mean = np.asarray(data["obs_mean"], dtype=np.float64)
        self.obs_std = np.sqrt(np.asarray(data["obs_var"], dtype=np.float64)
                               + float(data["epsilon"]))
        self.clip_obs = float(data["clip_obs"])
        self.obs_size = self.weights[0][0].shape[1]
        self.action_size = self.weights[-1][0].shape[0]

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """``VecNormalize``'s observation map: ``clip((obs - mean) / sqrt(var + eps), +-clip)``."""
        obs = np.asarray(obs, dtype=np.float64)
        if not self.norm_obs:
            return obs
        return np.clip((obs - self.obs_mean) / self.obs_std, -self.clip_obs, self.clip_obs)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic actions (..., action_size) in [-1, 1] from raw observations (..., D)."""
        x = self.normalize(obs)
        lead = x.shape[:-1]
        x = np.ascontiguousarray(x.reshape(-1, x.shape[-1]))
        act = _ACTIVATIONS[self.activation]
        for k, (WT, b) in enumerate(self._layers):
            x = _dense(x, WT, b, act if k < len(self._layers) - 1 else 0)
        return np.clip(x, -1.0, 1.0).reshape(lead + (x.shape[-1],))


class PolicyFileError(PolicyInputError):
    """A policy file that is not what :mod:`training.export` writes: ``"policy file <path>:
    <what> must <rule>, got <got>"``."""

    def __init__(self, path: str, what: str, rule: str, got):
        super().__init__(f"policy file {path}: {what} must {rule}, got {got}")


def read_policy_file(path: str, required: tuple = ()) -> tuple:
    """``(MLP, meta dict)`` from an exported ``policy.npz``, the whole file checked first (the
    ``meta`` keys ``required`` and every one of :data:`META_KEYS` present, the layer chain
    against them, the observation statistics): :class:`PolicyFileError` (a ``ValueError``)
    naming the file, the array or key and what it must be."""
    arrays = _read_arrays(path)
    meta = _check_meta(arrays["meta"], path, required)
    _check_arrays(arrays, path, meta)
    return MLP(arrays), meta


_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")  # what np.load takes for an .npz archive


def _read_arrays(path: str) -> dict:
    """Every array of the archive at ``path``, read without pickle; all of the policy file's
    arrays present."""
    with open(path, "rb") as f:
        head = f.read(6)
    rule = "be an .npz archive as training.export writes"
    if not head.startswith(_ZIP_MAGIC):  # else np.load would read it as one array or a pickle
        got = "an .npy file (one array)" if head == b"\x93NUMPY" else f"a file starting {head!r}"
        raise PolicyFileError(path, "the file", rule, got)
    out = {}
    try:
        with np.load(path, allow_pickle=False) as data:
            for name in data.files:
                out[name] = data[name]
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:  # damaged, or pickle only
        raise PolicyFileError(path, "the file", rule, f"{type(err).__name__}: {err}") from None
    n_layers = _n_layers(out)
    layers = [f"{c}{k}" for k in range(n_layers) for c in "wb"]
    for name in (layers or ["w0"]) + list(FIXED_ARRAYS):
        if name not in out:
            raise PolicyFileError(path, "the archive", f"hold array {name!r} (the layers w0, "
                                  f"b0, ..., then {', '.join(FIXED_ARRAYS)})",
                                  f"arrays {sorted(out)}")
    stray = sorted(k for k in out if re.fullmatch(r"[wb]\d+", k) and k not in layers)
    if stray:
        raise PolicyFileError(path, f"array {stray[0]!r}", f"continue the layer chain "
                              f"w0 .. b{n_layers - 1}", f"no w{n_layers} before it")
    return out


def _n_layers(a: dict) -> int:
    k = 0
    while f"w{k}" in a:
        k += 1
    return k


def _check_arrays(a: dict, path: str, meta: dict) -> None:
    """The layers chain from the obs size of ``meta`` to its action size; the observation
    statistics fit the first layer; every number is finite (``clip_obs`` may be inf when
    ``norm_obs`` is off: export writes that)."""
    sizes = [(key, size) for key, size in (("layout", _layout_size(meta.get("layout"))),
                                           ("obs_size", meta.get("obs_size")))
             if size is not None]
    if len(sizes) == 2 and sizes[0][1] != sizes[1][1]:
        raise PolicyFileError(path, "meta['obs_size']", f"be {sizes[0][1]} (the obs size of "
                              f"meta['layout'])", sizes[1][1])
    source, width = sizes[0] if sizes else (None, None)
    n_layers = _n_layers(a)
    for k in range(n_layers):
        W, b = a[f"w{k}"], a[f"b{k}"]
        if W.ndim != 2 or 0 in W.shape:
            raise PolicyFileError(path, f"w{k}", "be a 2-D matrix (outputs, inputs)",
                                  f"shape {W.shape}")
        if width is not None and W.shape[1] != width:
            why = f"w{k - 1} gives {width} outputs" if k else f"the obs size of meta[{source!r}]"
            raise PolicyFileError(path, f"w{k}", f"have {width} columns ({why})",
                                  f"shape {W.shape}")
        if b.shape != (W.shape[0],):
            if k + 1 < n_layers:
                after, what = a[f"w{k + 1}"].shape[1:2], f"w{k + 1}'s columns"
            else:
                after, what = (meta.get("action_size"),), "meta['action_size']"
            if len(after) == 1 and b.shape == after:  # both neighbours agree: w_k is odd
                raise PolicyFileError(path, f"w{k}", f"have {after[0]} rows (as b{k} and "
                                      f"{what})", f"shape {W.shape}")
            raise PolicyFileError(path, f"b{k}", f"have shape ({W.shape[0]},) (one per row of "
                                  f"w{k})", f"shape {b.shape}")
        _check_finite(a, f"w{k}", path)
        _check_finite(a, f"b{k}", path)
        width = W.shape[0]
    if "action_size" in meta and width != meta["action_size"]:
        raise PolicyFileError(path, f"w{n_layers - 1}", f"have {meta['action_size']} rows "
                              f"(meta['action_size'])", f"shape {a[f'w{n_layers - 1}'].shape}")
    D = a["w0"].shape[1]
    for name in ("obs_mean", "obs_var"):
        if a[name].shape != (D,):
            raise PolicyFileError(path, name, f"have shape ({D},) (w0's input width)",
                                  f"shape {a[name].shape}")
        _check_finite(a, name, path)
    for name in ("clip_obs", "epsilon", "norm_obs", "activation"):
        if a[name].shape != ():
            raise PolicyFileError(path, name, "be a single value", f"shape {a[name].shape}")
    if a["norm_obs"].dtype != np.bool_:
        raise PolicyFileError(path, "norm_obs", "be a bool", f"dtype {a['norm_obs'].dtype}")
    norm = bool(a["norm_obs"])
    _check_finite(a, "epsilon", path)
    if a["epsilon"] < 0:
        raise PolicyFileError(path, "epsilon", "be >= 0", a["epsilon"].item())
    neg = np.flatnonzero(a["obs_var"] < 0)
    if neg.size:
        raise PolicyFileError(path, "obs_var", "be >= 0 (a variance)",
                              f"{a['obs_var'][neg[0]]} at index {neg[0]}")
    zero = np.flatnonzero(a["obs_var"] + a["epsilon"] <= 0)
    if norm and zero.size:
        raise PolicyFileError(path, "obs_var + epsilon", "be > 0 (normalizing divides by its "
                              "square root)", f"0 at index {zero[0]}")
    clip = a["clip_obs"]
    if clip.dtype.kind not in "fiu" or not clip > 0 or (norm and not np.isfinite(clip)):
        rule = "be a finite number > 0 (norm_obs is on)" if norm else "be a number > 0"
        raise PolicyFileError(path, "clip_obs", rule, repr(clip.item()))
    if a["activation"].dtype.kind != "U" or str(a["activation"]) not in _ACTIVATIONS:
        raise PolicyFileError(path, "activation", f"be one of {sorted(_ACTIVATIONS)}",
                              repr(a["activation"].item()))


def _check_finite(a: dict, name: str, path: str) -> None:
    """Array ``name`` of ``a`` holds finite real numbers."""
    x = a[name]
    if x.dtype.kind not in "fiu":
        raise PolicyFileError(path, name, "hold real numbers", f"dtype {x.dtype}")
    finite = np.isfinite(x)
    if not finite.all():
        at = np.unravel_index(int(np.argmin(finite)), x.shape)
        where = "" if x.ndim == 0 else f" at index {tuple(int(i) for i in at)}"
        raise PolicyFileError(path, name, "be finite", f"{x[at]}{where}")


def _layout_size(layout) -> int | None:
    """The observation size of ``layout`` if it is an ``ObservationLayout.as_dict()``, else
    ``None``."""
    try:
        slots = [layout[b]["slots"] for b in ("neighbours", "nearby", "obstacles")]
    except (KeyError, TypeError):
        return None
    if not all(_whole(x, 0) for x in slots):
        return None
    rebuilt = ObservationLayout(*slots)
    return rebuilt.size if rebuilt.as_dict() == layout else None


def _whole(x, low: int) -> bool:
    return isinstance(x, int) and not isinstance(x, bool) and x >= low


_META_RULES = {
    "scenario": (lambda v: isinstance(v, str) and v != "", "be a scenario name"),
    "overrides": (lambda v: isinstance(v, dict), "be a JSON object of config overrides"),
    "layout": (lambda v: _layout_size(v) is not None,
               "be an observation layout (envs.core.layout.ObservationLayout(...).as_dict())"),
    "obs_size": (lambda v: _whole(v, 1), "be an integer >= 1"),
    "action_size": (lambda v: _whole(v, 1), "be an integer >= 1"),
    "residual": (lambda v: v is None or v in baselines.POLICIES,
                 f"be null or a scripted policy of {sorted(baselines.POLICIES)}"),
    "residual_scale": (lambda v: isinstance(v, numbers.Real) and not isinstance(v, bool)
                       and math.isfinite(v) and v >= 0, "be a finite number >= 0"),
}


def _check_meta(text: np.ndarray, path: str, required: tuple) -> dict:
    """The ``meta`` entry as a dict: a JSON object with every key of ``required``, each of
    :data:`META_KEYS` present valid."""
    if text.shape != () or text.dtype.kind != "U":
        raise PolicyFileError(path, "meta", "be one string (JSON)",
                              f"dtype {text.dtype}, shape {text.shape}")
    try:
        meta = json.loads(str(text))
    except json.JSONDecodeError as err:
        raise PolicyFileError(path, "meta", "be a JSON object", f"text that is not JSON "
                              f"({err})") from None
    if not isinstance(meta, dict):
        raise PolicyFileError(path, "meta", "be a JSON object", f"a {type(meta).__name__}")
    for key in required:
        if key not in meta:
            raise PolicyFileError(path, "meta", f"have key {key!r} (load_policy reads "
                                  f"{', '.join(required)})", f"keys {sorted(meta)}")
    for key, (ok, rule) in _META_RULES.items():
        if key in meta and not ok(meta[key]):
            shown = repr(meta[key])
            raise PolicyFileError(path, f"meta[{key!r}]", rule,
                                  shown if len(shown) <= 80 else shown[:77] + "...")
    return meta


class LearnedPolicy(Policy):
    """An exported MLP as a :class:`baselines.base.Policy` for an env of its scenario."""

    name = "learned"

    def __init__(self, env, path: str, name: str | None = None):
        import os

        if os.path.isdir(path):
            path = os.path.join(path, "policy.npz")
        if not os.path.exists(path):
            raise FileNotFoundError(f"load_policy: no policy file at {path}")
        self.mlp, self.meta = read_policy_file(path, required=META_KEYS)
        self.path = path
        if name is not None:
            self.name = name
        super().__init__(env)
        self.base = None
        if self.meta["residual"]:
            self.base = baselines.make(self.meta["residual"], env)
        self.residual_scale = float(self.meta["residual_scale"])

    def check_env(self) -> None:
        """The env must give the observation layout and action size the MLP was trained on."""
        trained = self.meta["layout"]
        here = self.layout.as_dict()
        if trained != here:
            raise ValueError(
                f"{self.name}: trained on observations laid out as {trained} "
                f"(scenario {self.meta['scenario']!r}, overrides {self.meta['overrides']}); this "
                f"env's layout is {here}. Match max in-degree, n_nearby and n_obstacle_slots "
                f"(e.g. parallel_env(..., n_nearby=...)).")
        sizes = set(self.action_model.sizes.tolist())
        if sizes != {self.mlp.action_size}:
            raise ValueError(f"{self.name}: the MLP outputs {self.mlp.action_size} action "
                             f"entries; this env's bodies take {sorted(sizes)} (constraints "
                             f"m = {self.action_model.m.tolist()})")

    def reset(self) -> None:
        if self.base is not None:
            self.base.reset()

    def act_array(self, obs: np.ndarray, infos: dict | None = None) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        k = self.mlp.action_size
        out = np.zeros(obs.shape[:-1] + (6,))
        a = self.mlp(obs)
        if self.base is not None:
            a = residual_action(self.base.act_array(obs, infos)[..., :k], a, self.residual_scale)
        out[..., :k] = a
        return out


def residual_action(base: np.ndarray, correction: np.ndarray, scale: float) -> np.ndarray:
    """``clip(base + scale * clip(correction, -1, 1), -1, 1)``: a residual policy's action, the
    one map used in training (:mod:`training.vec_env`'s action filter) and in inference."""
    return np.clip(base + scale * np.clip(correction, -1.0, 1.0), -1.0, 1.0)


def load_policy(path: str, env, name: str | None = None) -> LearnedPolicy:
    """The learned policy in ``path`` (a ``policy.npz``, or a folder holding one) for ``env``."""
    policy = LearnedPolicy(env, path, name=name)
    policy.reset()
    return policy
