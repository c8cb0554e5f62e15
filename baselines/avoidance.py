"""SPEC 5.4 (holonomic) and 5.5 (nonholonomic) synchronization with collision and obstacle
avoidance, symmetric graphs (SA2/SA3).

Body-frame form of SPEC 5.4 (``g`` is rotation-equivariant, ``R^T g(x) = g(R^T x)``):
``u_i = R_i^T v_c - k [ -sum_j w_ij offset_ij + sum_{nearby j} g(-position_ij)
+ sum_{obstacles k} g(-point_ik) ]``, each ``g`` from :func:`envs.core.potentials.avoidance_g`
(zero outside ``r < d < R``). Every body within ``R`` must fit in the ``nearby`` slots, and every
obstacle within ``R`` in the ``obstacles`` slots (``n_obstacle_slots``, default ``min(K, 4)``), for
this to equal the SPEC sums (nearest first, so any dropped one is the farthest).
"""
from __future__ import annotations

import numpy as np

from envs.core.potentials import avoidance_g

from .base import (Policy, attitude_term, consensus_term, project, require_holonomic,
                   require_no_reference, require_sensing, steering, twist)
from .nonholonomic import LocallySwitched, LocalSwitch


class _AvoidanceBase(Policy):
    spec = "SPEC 5.4"

    def check_env(self) -> None:
        c = self.config
        if not c.graph.is_symmetric:
            raise ValueError(
                f"{self.name}: {self.spec} needs symmetric weights (SA2/SA3: an undirected, "
                f"connected graph), so that the law descends V_c; this env's graph is directed "
                f"({c.graph!r})")
        require_sensing(self, f"{self.spec} repels")

    def velocity(self, obs) -> np.ndarray:
        """The SPEC 5.4 body velocity ``u_i`` (..., n, 3), before projection and saturation.

        Body-body repulsion only when the task has collisions on, as in ``V_c`` (SPEC 6)."""
        L, c = self.layout, self.config
        r, R = c.collision_radius, c.avoidance_radius
        grad = -consensus_term(L, obs)  # sum_j w_ij R_i^T (z_i - z_j)
        if c.collisions and L.block("nearby").slots:
            x = -L.get(obs, "nearby", "position")  # R_i^T (p_i - p_j)
            grad = grad + (avoidance_g(x, r, R) * L.get(obs, "nearby", "mask")).sum(axis=-2)
        if L.block("obstacles").slots:
            x = -L.get(obs, "obstacles", "point")  # R_i^T (p_i - pt_ik)
            grad = grad + (avoidance_g(x, r, R) * L.get(obs, "obstacles", "mask")).sum(axis=-2)
        return L.get(obs, "reference", "v_c")[..., 0, :] - self.gains["k"] * grad


class Avoidance(_AvoidanceBase):
    """SPEC 5.4: ``v_i = u_i`` (``K_i = k I``), ``w_i = w_c + k_e sum_j w_ij sk(R_i^T R_j)``.

    With ``v_c = 0`` this is ``-(k/2) grad V_c`` in positions and a descent direction of the
    attitude term. The env's direction-preserving saturation rescales each body's linear and
    angular velocity by a positive factor each, which keeps both descent directions (the two
    parts of ``V_c`` are separate: positions, attitudes), so ``V_c`` does not increase (up to the
    ZOH discretisation). It can stop where attraction and repulsion balance (SPEC 5.4's
    deadlocks). Needs ``m_i = 0``.
    """

    name = "avoidance"

    @classmethod
    def default_gains(cls) -> dict:
        return {"k": 1.0, "k_e": 1.0}

    def check_env(self) -> None:
        require_holonomic(self, "SPEC 5.4")
        super().check_env()

    def twists(self, obs, infos=None):
        L, g = self.layout, self.gains
        w = L.get(obs, "reference", "w_c")[..., 0, :] + g["k_e"] * attitude_term(L, obs)
        return twist(self.velocity(obs), w)


class NonholonomicAvoidance(LocallySwitched, _AvoidanceBase):
    """SPEC 5.5: ``v_i = P_i u_i``, ``w_i = k_w cross(q_i, u_i / |u_i|)`` with ``u_i`` of 5.4;
    then, as 5.2's step 2, attitudes with ``v_i = 0``, ``w_i = k_w sum_j w_ij sk(R_i^T R_j)``.

    ``P_i u_i`` has ``u_i . P_i u_i >= 0``, so the position part of ``V_c`` still does not
    increase and no collision occurs (continuous time). Steering alone leaves attitudes wherever
    it put them; the step-2 switch is the local :class:`baselines.nonholonomic.LocalSwitch`
    (``switch_on = 0`` disables it). A body in step 2 stands still, which cannot create a
    collision: the moving bodies still repel it; it would drop a reference motion, so tasks with
    ``v_c`` or ``w_c`` are refused, as 5.2's are.
    """

    name = "nonholonomic_avoidance"
    spec = "SPEC 5.5 (the SPEC 5.4 law, projected)"

    @classmethod
    def default_gains(cls) -> dict:
        return {"k": 1.0, "k_w": 1.0, **LocalSwitch.GAINS}

    def check_env(self) -> None:
        require_no_reference(self, "SPEC 5.5 (5.2's step 2)")
        super().check_env()

    def twists(self, obs, infos=None):
        L, g = self.layout, self.gains
        u = self.velocity(obs)
        two = self.switch(L, obs, consensus_term(L, obs))[..., None]
        v = np.where(two, 0.0, project(self.action_model, u))
        w = g["k_w"] * np.where(two, attitude_term(L, obs), steering(self.action_model, u))
        return twist(v, w)
