"""SPEC 5.1: passivity-based output synchronization (holonomic bodies, graph A2)."""
from __future__ import annotations

from .base import Policy, attitude_term, consensus_term, require_holonomic, twist


class Passivity(Policy):
    """``v_i = R_i^T v_c + k_p sum_j w_ij R_i^T (z_j - z_i)``,
    ``w_i = w_c + k_e sum_j w_ij sk(R_i^T R_j)`` (SPEC 5.1).

    Works on any strongly connected graph (A2, directed allowed); needs ``m_i = 0`` for every body.
    With formation offsets ``z = p + d`` the position term drives ``p_i - p_j -> d_j - d_i``.
    Default gains: the seed's example graph has in-degrees up to 6, so ``k_p = k_e = 1`` keeps
    ``k dt lambda_max(L)`` well inside the forward-Euler stability region at ``dt = 0.05``.
    """

    name = "passivity"

    @classmethod
    def default_gains(cls) -> dict:
        return {"k_p": 1.0, "k_e": 1.0}

    def check_env(self) -> None:
        require_holonomic(self, "SPEC 5.1")

    def twists(self, obs, infos=None):
        L, g = self.layout, self.gains
        v = L.get(obs, "reference", "v_c")[..., 0, :] + g["k_p"] * consensus_term(L, obs)
        w = L.get(obs, "reference", "w_c")[..., 0, :] + g["k_e"] * attitude_term(L, obs)
        return twist(v, w)
