"""SPEC 5.3: planar rendezvous of unicycles (Dimarogonas and Kyriakopoulos, IEEE TAC 2007)."""
from __future__ import annotations

import numpy as np

from .base import Policy, consensus_term


class Unicycle(Policy):
    """``v_i = -k_p sgn(delta_i . h_i) |delta_i|``, ``w_i = -k_w wrap(theta_i - theta_nh_i)``
    (SPEC 5.3 with the sign **Fix**: ``sgn(x) = +1`` for ``x >= 0``, else ``-1``).

    In body coordinates (``h_i`` = body ``x``): ``R_i^T delta_i = a_i = -sum_j w_ij offset_ij``,
    so ``delta_i . h_i = a_x`` and ``theta_nh_i - theta_i`` is the bearing ``atan2(a_y, a_x)`` of
    ``a_i``. Hence ``v_i = -k_p sgn(a_x) |a_i|`` (always towards the neighbours, forward or
    backward) and ``w_i = k_w atan2(a_y, a_x)`` (turns the heading onto the line of ``delta_i``),
    in [-pi, pi): SPEC wraps ``theta_i - theta_nh_i`` to (-pi, pi] before the minus, so with the
    neighbours dead ahead (``a_y = 0 > a_x``, a bearing of +-pi) the turn is -pi. ``k_p = k_w = 1`` is the paper's law; the env saturates at
    ``v_max``/``w_max`` (direction preserved per part). The ``atan2`` of a zero vector is 0.
    """

    name = "unicycle"

    @classmethod
    def default_gains(cls) -> dict:
        return {"k_p": 1.0, "k_w": 1.0}

    def check_env(self) -> None:
        if not self.config.planar:
            raise ValueError(f"{self.name}: SPEC 5.3 is the planar unicycle variant; this env is "
                             "3D (planar=False)")
        if np.any(self.config.v_c != 0) or np.any(self.config.w_c != 0):
            raise ValueError(f"{self.name}: SPEC 5.3 is plain rendezvous; expected v_c = w_c = 0")

    def twists(self, obs, infos=None):
        g = self.gains
        a = -consensus_term(self.layout, obs)  # R_i^T delta_i, planar: a_z = 0
        out = np.zeros(a.shape[:-1] + (6,))
        sgn = np.where(a[..., 0] >= 0.0, 1.0, -1.0)
        out[..., 0] = -g["k_p"] * sgn * np.hypot(a[..., 0], a[..., 1])
        bearing = np.arctan2(a[..., 1], a[..., 0])
        out[..., 5] = g["k_w"] * np.where(bearing >= np.pi, -np.pi, bearing)  # (+-0.0): [-pi, pi)
        return out
