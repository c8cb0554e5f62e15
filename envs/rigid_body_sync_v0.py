"""Versioned entry points, as PettingZoo names them: ``env`` (AEC), ``parallel_env``, ``raw_env``."""
from pettingzoo.utils import parallel_to_aec, wrappers

from .rigid_body_sync import __doc__ as _doc
from .rigid_body_sync import raw_env

__doc__ = _doc


def parallel_env(scenario: str = "sync", render_mode=None, **overrides) -> raw_env:
    """The ParallelEnv for ``scenario`` with config ``overrides`` (see :mod:`envs.config`)."""
    return raw_env(scenario=scenario, render_mode=render_mode, **overrides)


def env(scenario: str = "sync", render_mode=None, **overrides):
    """The AEC env: :func:`parallel_env` through ``parallel_to_aec``, order-enforced."""
    aec = parallel_to_aec(parallel_env(scenario, render_mode, **overrides))
    return wrappers.OrderEnforcingWrapper(aec)


__all__ = ["env", "parallel_env", "raw_env"]
