"""``Policy``: the one base class of every scripted (and wrapped learned) policy.

A policy sees, per body, only that body's observation (laid out by ``env.obs_layout``) and what a
body knows of itself and of the task's design (its action model, ``r``, ``R``, gains). Subclasses
implement :meth:`Policy.twists` on the stacked observations of all bodies at once; this class turns
physical body twists into env actions in one place
(:meth:`envs.core.constraints.ActionModel.encode`: projection onto the allowed directions, scaling
by ``v_max``/``w_max``, direction-preserving saturation). The module's functions below are the
observation algebra shared by the controller families (read by name from the layout).
"""
from __future__ import annotations

import math
import numbers
from typing import ClassVar, NamedTuple

import numpy as np

from envs.config import real_array
from envs.core.so3 import sk


class PolicyInputError(ValueError):
    """Bad input to a policy (a gain, a policy file): the evaluation raises it as it is, not as a
    policy that does not fit the env (:class:`baselines.evaluate.PolicyNotApplicable`)."""


class GainError(PolicyInputError):
    """A gain is not a value its law allows: bad input, not a policy that does not fit the env."""


#: largest gain of any law: gain x error (errors up to the world limit, 1e9) stays far from
#: float overflow (a gain of 1e154 overflowed |u| in a saturation to inf, then NaN or 0)
MAX_GAIN = 1e12


class GainRange(NamedTuple):
    """The values a gain may take: a finite real number from ``low`` (excluded if ``open_low``)
    to ``high``, a whole number if ``integer``; ``why`` says where the bound comes from."""

    low: float = 0.0
    open_low: bool = False
    high: float = MAX_GAIN
    integer: bool = False
    why: str = ""

    def text(self) -> str:
        kind = "an integer" if self.integer else "a finite real number"
        bound = f"{'>' if self.open_low else '>='} {self.low:g}"
        bound += f" and <= {self.high:g}"
        return f"{kind} {bound}" + (f" ({self.why})" if self.why else "")


#: a gain not in :attr:`Policy.gain_ranges`: SPEC 5 bounds it nowhere, so it is only kept in
#: [0, MAX_GAIN]
ANY_GAIN = GainRange()


class Policy:
    """Base class. ``act(observations, infos) -> actions`` for all bodies of a ParallelEnv."""

    #: short name used by ``baselines.make``
    name = "policy"
    #: the gains whose law bounds them more than :data:`ANY_GAIN` does, by name (the same name
    #: means the same role in every policy); a subclass adds its own
    gain_ranges: ClassVar[dict] = {
        "k": GainRange(open_low=True, why="SPEC 5.4: K_i = k I positive definite"),
    }

    def __init__(self, env, **gains):
        self.env = env.unwrapped if hasattr(env, "unwrapped") else env
        if not all(hasattr(self.env, a) for a in ("config", "obs_layout", "action_model",
                                                   "possible_agents")):
            raise TypeError(f"{type(self).__name__}: env must be a rigid_body_sync_v0 env "
                            f"(parallel_env(...), or its AEC env), got {type(env).__name__}")
        self.config = self.env.config
        self.layout = self.env.obs_layout
        self.action_model = self.env.action_model
        self.agents = list(self.env.possible_agents)
        self._agent_set = frozenset(self.agents)
        self.gains = self.check_gains(gains, name=self.name)
        self.check_env()

    @classmethod
    def check_gains(cls, gains: dict, name: str | None = None) -> dict:
        """The default gains updated by ``gains``, each checked: ``KeyError`` for an unknown
        name, :class:`GainError` (naming the policy, the gain and what it may be) for a value
        that is not a real number (bool and str are not) in its :class:`GainRange`. A gain whose
        default is ``None`` (a design constant derived from the task) may also be ``None``."""
        name = name or cls.name
        defaults = cls.default_gains()
        unknown = set(gains) - set(defaults)
        if unknown:
            raise KeyError(f"{name}: unknown gains {sorted(unknown)}; expected {sorted(defaults)}")
        for key, value in gains.items():
            if value is None and defaults[key] is None:
                continue
            rule = cls.gain_ranges.get(key, ANY_GAIN)
            x = math.nan
            if isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_)):
                try:
                    x = float(value)
                except OverflowError:  # an int beyond float range
                    x = math.inf
            if not (math.isfinite(x) and (x > rule.low if rule.open_low else x >= rule.low)
                    and x <= rule.high and (not rule.integer or x == int(x))):
                extra = " or None (the default)" if defaults[key] is None else ""
                shown = repr(value) if len(repr(value)) <= 40 else repr(value)[:37] + "..."
                raise GainError(f"{name}: gain {key} must be {rule.text()}{extra}, got {shown}")
        return dict(defaults, **gains)

    # -------------------------------------------------------------- to override
    #: the methods a policy class overrides at least one of: ``act`` ends in ``act_array``, which
    #: ends in ``twists``, which this class leaves unimplemented
    ACT_METHODS: ClassVar[tuple] = ("twists", "act_array", "act")

    @classmethod
    def implements_act(cls) -> bool:
        """Whether ``act`` computes actions: ``cls`` overrides one of :attr:`ACT_METHODS`
        (else it ends in this class's ``twists``, ``NotImplementedError``)."""
        return any(getattr(cls, m) is not getattr(Policy, m) for m in cls.ACT_METHODS)

    @classmethod
    def default_gains(cls) -> dict:
        return {}

    def check_env(self) -> None:
        """Raise ``ValueError`` naming the assumption (SPEC 3, 5) if the env does not fit."""

    def reset(self) -> None:
        """Forget any internal state (called at the start of each episode)."""

    def twists(self, obs: np.ndarray, infos: dict | None) -> np.ndarray:
        """Body twists (..., n, 6) = (v, w) from observations (..., n, D)."""
        raise NotImplementedError

    # -------------------------------------------------------------- shared
    def act_array(self, obs: np.ndarray, infos: dict | None = None) -> np.ndarray:
        """Padded actions (..., n, 6) in [-1, 1] from stacked observations (..., n, D)."""
        return self.action_model.encode(self.twists(np.asarray(obs, dtype=np.float64), infos))

    def act(self, observations: dict, infos: dict | None = None) -> dict:
        """Actions for every live agent of ``observations`` (a ParallelEnv step's dict of
        finite real arrays of the layout's width; ``ValueError``/``KeyError`` naming the body
        otherwise, before anything is computed)."""
        obs = self._stacked(observations)
        if obs is None:
            return {}
        padded = self.act_array(obs, infos)
        sizes = self.action_model.sizes
        return {a: padded[i, : sizes[i]].astype(np.float32)
                for i, a in enumerate(self.agents) if a in observations}

    def _stacked(self, observations) -> np.ndarray | None:
        """The checked observations (n, D), a missing body's row zero; ``None`` if none live."""
        if not isinstance(observations, dict):
            raise ValueError(f"{self.name}: observations must be a dict agent -> array, got "
                             f"{type(observations).__name__}")
        if len(observations) == len(self.agents):  # the common case: one vectorised check
            try:
                obs = np.asarray([observations[a] for a in self.agents])
            except (KeyError, TypeError, ValueError):
                obs = None
            if obs is not None and obs.shape == (len(self.agents), self.layout.size) \
                    and obs.dtype.kind in "fiu" and np.isfinite(obs).all():
                return obs
        for a in observations:  # slow path: name the culprit
            if a not in self._agent_set:
                raise KeyError(f"{self.name}: unknown agent {a!r} in observations; agents are "
                               f"body_0 ... body_{len(self.agents) - 1}")
        if not observations:
            return None
        zero = np.zeros(self.layout.size)
        return np.stack([zero if a not in observations else
                         self._one_observation(a, observations[a]) for a in self.agents])

    def _one_observation(self, agent, x) -> np.ndarray:
        D = self.layout.size
        arr = real_array(x)
        if arr is None:
            raise ValueError(f"{self.name}: observation of {agent} must be real numbers, shape "
                             f"({D},); got {type(x).__name__}")
        if arr.shape != (D,):
            raise ValueError(f"{self.name}: observation of {agent} must have shape ({D},), got "
                             f"{arr.shape}")
        if not np.isfinite(arr).all():
            bad = int(np.flatnonzero(~np.isfinite(arr))[0])
            raise ValueError(f"{self.name}: observation of {agent} must be finite, got "
                             f"{arr[bad]} at index {bad}")
        return arr


# ------------------------------------------------------------------ observation algebra
# Shared by every controller family; each reads the published layout by name only.

def computes_arrays(policy) -> bool:
    """Whether ``policy.act_array`` computes actions: a :class:`Policy` whose class overrides
    ``twists`` or ``act_array`` (one that overrides only ``act`` inherits an ``act_array`` that
    ends in the unimplemented ``twists``), or any other object with a callable ``act_array``."""
    if isinstance(policy, Policy):
        cls = type(policy)
        return cls.twists is not Policy.twists or cls.act_array is not Policy.act_array
    return callable(getattr(policy, "act_array", None))


def require_holonomic(policy, spec: str) -> None:
    """Raise ``ValueError`` unless every body of ``policy``'s env is holonomic and 3D (m_i = 0),
    the assumption of ``spec`` (SPEC 5.1, 5.4)."""
    m = policy.action_model.m
    if policy.config.planar or np.any(m != 0):
        bad = np.flatnonzero(m != 0)
        # the first body named, not every m_i: one line at any n
        which = "" if not bad.size else \
            f" for {bad.size} of {m.size} bodies (first {policy.agents[bad[0]]}, m = {m[bad[0]]})"
        raise ValueError(
            f"{policy.name}: {spec} assumes holonomic bodies (m_i = 0 for every body, 3D); this "
            f"env has constraints m_i != 0{which}"
            + (" (planar variant)" if policy.config.planar else ""))


def require_no_reference(policy, spec: str) -> None:
    """Raise ``ValueError`` unless the task has no reference motion (``v_c = w_c = 0``): a law
    whose step 2 stands still (SPEC 5.2, and 5.5 after it) would drop it."""
    c = policy.config
    if np.any(c.v_c != 0) or np.any(c.w_c != 0):
        raise ValueError(f"{policy.name}: {spec} is stated without reference motion (its step 2 "
                         f"stands still); expected v_c = w_c = 0, got v_c = {c.v_c.tolist()}, "
                         f"w_c = {c.w_c.tolist()}")


def require_sensing(policy, purpose: str) -> None:
    """Raise ``ValueError`` unless the observation has ``nearby`` slots where bodies collide and
    ``obstacles`` slots where there are obstacles: what ``purpose`` (e.g. "SPEC 5.4 repels")
    needs to see."""
    c = policy.config
    if c.collisions and c.n_nearby == 0:
        raise ValueError(f"{policy.name}: {purpose} nearby bodies, but the observation has no "
                         "'nearby' slots (n_nearby = 0)")
    if len(c.obstacles) and c.n_obstacle_slots == 0:
        raise ValueError(f"{policy.name}: {purpose} obstacles, but the observation has no "
                         "'obstacles' slots (n_obstacle_slots = 0)")


def consensus_term(layout, obs: np.ndarray) -> np.ndarray:
    """``sum_j w_ij R_i^T (z_j - z_i)`` (..., n, 3) from the ``neighbours`` block (SPEC 5.1-5.4).

    Equals ``-a_i`` of SPEC 5.2 (``a_i = R_i^T sum_j w_ij (z_i - z_j)``); with offsets ``d = 0``
    it is the body-frame pull towards the neighbours.
    """
    off = layout.get(obs, "neighbours", "offset")
    w = layout.get(obs, "neighbours", "weight") * layout.get(obs, "neighbours", "mask")
    return (w * off).sum(axis=-2)


def attitude_term(layout, obs: np.ndarray) -> np.ndarray:
    """``sum_j w_ij sk(R_i^T R_j)`` (..., n, 3) from the ``neighbours`` block (SPEC 5.1-5.4)."""
    M = layout.get(obs, "neighbours", "attitude")  # (..., slots, 9) row-major R_i^T R_j
    w = (layout.get(obs, "neighbours", "weight") * layout.get(obs, "neighbours", "mask"))[..., 0]
    return np.einsum("...s,...sk->...k", w, sk(M.reshape(M.shape[:-1] + (3, 3))))


def local_disagreement(layout, obs: np.ndarray) -> np.ndarray:
    """``max_j |R_i^T (z_j - z_i)|`` over the body's graph neighbours (..., n): what a body can
    see of the synchronization error (0 with no neighbour)."""
    off = layout.get(obs, "neighbours", "offset")
    mask = layout.get(obs, "neighbours", "mask")[..., 0]
    return (np.linalg.norm(off, axis=-1) * mask).max(axis=-1)


def steering(action_model, u: np.ndarray, tiny: float = 1e-9) -> np.ndarray:
    """``cross(q_i, u_i / |u_i|)`` (..., n, 3) of SPEC 5.2 step 1 and 5.5.

    ``q_i`` is the unit allowed direction: for ``m_i = 2`` the single allowed axis (the nose), for
    ``m_i <= 1`` the normalised projection ``P_i u_i / |P_i u_i|`` (the nose axis when ``u_i`` is
    exactly forbidden, so that the body still turns). Zero where ``|u_i| <= tiny`` (SPEC's guard).
    """
    nu = np.linalg.norm(u, axis=-1, keepdims=True)
    uh = u / np.maximum(nu, tiny)
    Pu = np.einsum("nij,...nj->...ni", action_model.projector, uh)
    nPu = np.linalg.norm(Pu, axis=-1, keepdims=True)
    nose = action_model.allowed[:, :, 0]  # (n, 3): first allowed axis, body x
    single = (action_model.m == 2)[:, None]
    q = np.where(single | (nPu <= tiny), nose, Pu / np.maximum(nPu, tiny))
    return np.where(nu > tiny, _cross(q, uh), 0.0)


def _cross(a, b):
    """``np.cross`` on (..., 3), written out (np.cross costs several times more on small arrays)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def project(action_model, v: np.ndarray) -> np.ndarray:
    """``P_i v_i`` (..., n, 3): the allowed part of body velocities (SPEC 4)."""
    return np.einsum("nij,...nj->...ni", action_model.projector, v)


def twist(v: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Stack ``(v, w)`` into body twists (..., n, 6)."""
    return np.concatenate([v, w], axis=-1)
