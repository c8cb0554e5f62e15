"""Nonholonomic constraints and the action model (SPEC 4).

Body ``i`` has ``m_i`` forbidden body-frame directions: ``m = 1`` forbids body ``y`` (no side-slip),
``m = 2`` forbids ``y`` and ``z`` (moves along its nose ``x`` only). The env's action holds only the
coefficients along the *allowed* directions, so no action can violate a constraint:

=======  ================================  ==================================================
variant  action (each in [-1, 1])          body twist
=======  ================================  ==================================================
3D, m    ``3 - m`` linear, then 3 angular  ``v = v_max Q_perp a_lin``, ``w = w_max a_ang``
planar   forward speed, yaw rate           ``v = (v_max a0, 0, 0)``, ``w = (0, 0, w_max a1)``
=======  ================================  ==================================================
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_EYE = np.eye(3)
# Allowed body directions for m = 0, 1, 2 (columns of Q_perp).
_ALLOWED = {0: _EYE[:, [0, 1, 2]], 1: _EYE[:, [0, 2]], 2: _EYE[:, [0]]}
_FORBIDDEN = {0: _EYE[:, []], 1: _EYE[:, [1]], 2: _EYE[:, [1, 2]]}


@dataclass(frozen=True, eq=False)
class ActionModel:
    """Per-body action layout and its decoding into body twists (SPEC 4).

    ``basis[i]`` (6 x 6) maps body ``i``'s action, zero-padded to 6, to its twist ``(v, w)``;
    ``sizes[i]`` is its action length; ``allowed[i]`` (3 x 3, zero-padded columns) is ``Q_perp``;
    ``forbidden[i]`` (3 x 2, zero-padded) holds the ``q^l``; ``projector[i] = Q_perp Q_perp^T``.
    """

    m: np.ndarray
    planar: bool
    v_max: float
    w_max: float
    sizes: np.ndarray
    basis: np.ndarray
    allowed: np.ndarray
    forbidden: np.ndarray
    projector: np.ndarray

    @classmethod
    def build(cls, m, planar: bool, v_max: float, w_max: float) -> "ActionModel":
        m = np.asarray(m, dtype=np.int64)
        n = m.shape[0]
        allowed = np.zeros((n, 3, 3))
        forbidden = np.zeros((n, 3, 2))
        basis = np.zeros((n, 6, 6))
        sizes = np.zeros(n, dtype=np.int64)
        for i, mi in enumerate(m):
            A = _ALLOWED[int(mi)]
            allowed[i, :, : A.shape[1]] = A
            forbidden[i, :, : int(mi)] = _FORBIDDEN[int(mi)]
            if planar:
                basis[i, 0, 0] = v_max
                basis[i, 5, 1] = w_max
                sizes[i] = 2
            else:
                k = 3 - int(mi)
                basis[i, :3, :k] = v_max * A
                basis[i, 3:, k : k + 3] = w_max * _EYE
                sizes[i] = k + 3
        projector = allowed @ np.swapaxes(allowed, -1, -2)
        for arr in (allowed, forbidden, basis, projector, sizes, m):
            arr.setflags(write=False)
        return cls(m, planar, float(v_max), float(w_max), sizes, basis, allowed, forbidden,
                   projector)

    @property
    def n(self) -> int:
        return int(self.m.shape[0])

    def decode(self, actions_padded: np.ndarray) -> np.ndarray:
        """Body twists (..., n, 6) from padded actions (..., n, 6) clipped to [-1, 1] (SPEC 4)."""
        a = np.clip(actions_padded, -1.0, 1.0)
        return np.einsum("nij,...nj->...ni", self.basis, a)

    def encode(self, twists: np.ndarray) -> np.ndarray:
        """Padded actions (..., n, 6) whose decoding is the twist's allowed part, saturated.

        The linear part is projected onto the allowed directions and scaled by ``1 / v_max``; if
        any coefficient exceeds 1 the whole linear part is shrunk by one factor (keeps its
        direction); likewise the angular part. This is the one place where a physical twist becomes
        an env action (SPEC 5).
        """
        twists = np.asarray(twists, dtype=float)
        v = twists[..., :3]
        w = twists[..., 3:]
        out = np.zeros(twists.shape[:-1] + (6,))
        lin = np.einsum("nji,...nj->...ni", self.allowed, v) / self.v_max  # Q_perp^T v
        if self.planar:
            lin = lin[..., :1]
            ang = w[..., 2:3] / self.w_max
        else:
            ang = w / self.w_max
        lin = _saturate(lin)
        ang = _saturate(ang)
        if self.planar:
            out[..., 0:1] = lin
            out[..., 1:2] = ang
            return out
        # scatter (lin, ang) into the first sizes[i] slots of each body
        k = 3 - self.m  # linear sizes
        cols = np.arange(6)
        lin_mask = cols[None, :] < k[:, None]
        ang_mask = (cols[None, :] >= k[:, None]) & (cols[None, :] < (k + 3)[:, None])
        lin_padded = np.concatenate([lin, np.zeros(lin.shape[:-1] + (3,))], axis=-1)
        out = np.where(lin_mask, lin_padded, 0.0)
        # angular components sit at columns k..k+2: gather from ang by column - k
        idx = np.clip(cols[None, :] - k[:, None], 0, 2)
        ang_g = np.take_along_axis(ang, np.broadcast_to(idx, ang.shape[:-1] + (6,)), axis=-1)
        out = np.where(ang_mask, ang_g, out)
        return out

    def unpad(self, actions_padded: np.ndarray, i: int) -> np.ndarray:
        """Body ``i``'s action from its padded row."""
        return actions_padded[..., i, : self.sizes[i]]


def _saturate(x: np.ndarray) -> np.ndarray:
    peak = np.abs(x).max(axis=-1, keepdims=True)
    return x / np.maximum(peak, 1.0)
