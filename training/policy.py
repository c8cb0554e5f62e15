"""Learned policies without torch: an exported MLP run in numpy, behind the baselines' API.

``policy.npz`` (written by :mod:`training.export`) holds the actor of an SB3 PPO model (the
layers of ``mlp_extractor.policy_net`` and ``action_net``), the ``VecNormalize`` observation
statistics, and a JSON ``meta`` entry (scenario, overrides, observation layout, action size,
residual). :func:`load_policy` gives a :class:`LearnedPolicy`, a :class:`baselines.base.Policy`
with ``reset()`` / ``act(observations, infos)``, so ``baselines.evaluate`` and the comparison
treat learned and scripted policies alike. The action is the Gaussian's mean (deterministic),
clipped to [-1, 1] as SB3's ``predict`` does; a residual policy adds ``residual_scale`` times it
to its base policy's action and clips again (the same map the training vec env applied).
"""
from __future__ import annotations

import json

import numpy as np

from baselines.base import Policy

_ACTIVATIONS = {"tanh": np.tanh, "relu": lambda x: np.maximum(x, 0.0)}


class MLP:
    """The exported actor: ``obs -> clip(mean action, -1, 1)`` in float64 numpy."""

    def __init__(self, data):
        self.weights = []
        k = 0
        while f"w{k}" in data:
            self.weights.append((np.asarray(data[f"w{k}"], dtype=np.float64),
                                 np.asarray(data[f"b{k}"], dtype=np.float64)))
            k += 1
        if not self.weights:
            raise ValueError("policy file holds no layers (expected w0, b0, ...)")
        self.activation = str(data["activation"])
        if self.activation not in _ACTIVATIONS:
            raise ValueError(f"policy file: unknown activation {self.activation!r}")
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
        act = _ACTIVATIONS[self.activation]
        for W, b in self.weights[:-1]:
            x = act(x @ W.T + b)
        W, b = self.weights[-1]
        return np.clip(x @ W.T + b, -1.0, 1.0)


def read_policy_file(path: str) -> tuple:
    """``(MLP, meta dict)`` from an exported ``policy.npz``."""
    with np.load(path, allow_pickle=False) as data:
        meta = json.loads(str(data["meta"]))
        return MLP(data), meta


class LearnedPolicy(Policy):
    """An exported MLP as a :class:`baselines.base.Policy` for an env of its scenario."""

    name = "learned"

    def __init__(self, env, path: str, name: str | None = None):
        import os

        if os.path.isdir(path):
            path = os.path.join(path, "policy.npz")
        if not os.path.exists(path):
            raise FileNotFoundError(f"load_policy: no policy file at {path}")
        self.mlp, self.meta = read_policy_file(path)
        self.path = path
        if name is not None:
            self.name = name
        super().__init__(env)
        self.base = None
        if self.meta.get("residual"):
            import baselines

            self.base = baselines.make(self.meta["residual"], env)
        self.residual_scale = float(self.meta.get("residual_scale", 0.0))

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
