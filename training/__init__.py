"""Learned policies: SB3 training on the batched core, shipped models, the comparison.

Imported lazily so that ``training.load_policy`` and ``training.shipped_policies`` (numpy only)
work without torch or stable-baselines3; ``training.make_vec_env`` needs both,
``training.make_gym_vec_env`` (a Gymnasium ``VectorEnv``) neither.
"""
from __future__ import annotations

import importlib

_LAZY = {
    "make_vec_env": ".vec_env",
    "BatchVecEnv": ".vec_env",
    "make_gym_vec_env": ".gym_vec",
    "GymVecEnv": ".gym_vec",
    "load_policy": ".policy",
    "LearnedPolicy": ".policy",
    "shipped_policies": ".shipped",
}


def __getattr__(name):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = sorted(_LAZY)
