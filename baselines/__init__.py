"""Scripted baselines (SPEC 5): the analytic controllers as policies.

``make(name, env, **gains)`` returns a :class:`baselines.base.Policy` with ``reset()`` and
``act(observations, infos) -> actions``; ``POLICIES`` maps each name to its class.
"""
from __future__ import annotations

from .avoidance import Avoidance, NonholonomicAvoidance
from .base import Policy
from .nonholonomic import NonholonomicLocal, NonholonomicOracle
from .passivity import Passivity
from .unicycle import Unicycle

POLICIES = {cls.name: cls for cls in (Passivity, NonholonomicOracle, NonholonomicLocal, Unicycle,
                                      Avoidance, NonholonomicAvoidance)}


def make(name: str, env, **gains) -> Policy:
    """The scripted policy ``name`` for ``env`` (ValueError if the env breaks its assumptions)."""
    if name not in POLICIES:
        raise KeyError(f"unknown policy {name!r}; expected one of {list(POLICIES)}")
    policy = POLICIES[name](env, **gains)
    policy.reset()
    return policy


def applicable(env) -> list:
    """A policy for ``env`` of every registered controller that accepts it (those whose SPEC
    assumptions ``env`` breaks are left out)."""
    out = []
    for name in POLICIES:
        try:
            out.append(make(name, env))
        except ValueError:
            pass
    return out


def __getattr__(name):
    # ``baselines.evaluate`` is both the harness module (``python -m baselines.evaluate``) and,
    # being a callable module, the function ``evaluate``; imported lazily so that ``-m`` does
    # not find it already loaded.
    if name == "evaluate":
        import importlib

        return importlib.import_module(".evaluate", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["POLICIES", "Policy", "applicable", "evaluate", "make"]
