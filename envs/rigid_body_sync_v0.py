"""Versioned entry points, as PettingZoo names them: ``env`` (AEC), ``parallel_env``, ``raw_env``."""
from pettingzoo.utils import wrappers
from pettingzoo.utils.conversions import parallel_to_aec_wrapper

from .rigid_body_sync import __doc__ as _doc
from .rigid_body_sync import raw_env

__doc__ = _doc


def parallel_env(scenario: str = "sync", render_mode=None, **overrides) -> raw_env:
    """The ParallelEnv for ``scenario`` with config ``overrides`` (see :mod:`envs.config`)."""
    return raw_env(scenario=scenario, render_mode=render_mode, **overrides)


class _checked_parallel_to_aec(parallel_to_aec_wrapper):
    """PettingZoo's ``parallel_to_aec`` conversion, with each action checked at its own agent's
    turn: the conversion only buffers it, so a bad one would be refused at the last agent's
    turn, named, and stay in the buffer (every retry refused until ``reset``). The buffer keeps a
    copy: the caller's array, changed before the last turn (one buffer reused for every agent),
    would otherwise be what is stepped."""

    def step(self, action):
        agent = self.agent_selection
        if not (self.terminations[agent] or self.truncations[agent]):
            action = self.env.check_action(agent, action)
        super().step(action)


def env(scenario: str = "sync", render_mode=None, **overrides):
    """The AEC env: :func:`parallel_env` through ``parallel_to_aec`` (each action checked at its
    own turn), order-enforced."""
    aec = _checked_parallel_to_aec(parallel_env(scenario, render_mode, **overrides))
    return wrappers.OrderEnforcingWrapper(aec)


__all__ = ["env", "parallel_env", "raw_env"]
