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
        try:
            module = importlib.import_module(_LAZY[name], __name__)
        except ModuleNotFoundError as err:
            if err.name is None or err.name.split(".")[0] in ("envs", "baselines", "training"):
                raise
            raise ModuleNotFoundError(
                f"training.{name} needs {err.name.split('.')[0]!r}, which is not installed; "
                f"install the "
                f"training extra: pip install torch --index-url "
                f"https://download.pytorch.org/whl/cpu && pip install -e '.[training]'",
                name=err.name) from err
        return getattr(module, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = sorted(_LAZY)
