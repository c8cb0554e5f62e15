"""Scenario presets: named starting points for :func:`make_config`.

Each preset is a dict of config fields; its horizon (``max_steps * dt``) is long enough for the
matching analytic controller of ``baselines`` to synchronize (see docs/BASELINES.md).
"""
from __future__ import annotations

import math

from .config import Config, build_config

SCENARIOS: dict = {
    # SPEC 5.1's set-up: the seed's directed example graph, holonomic bodies, rendezvous.
    "sync": dict(
        n_agents=4, graph="seed_example", constraints=0, collisions=False, offsets="none",
        dt=0.05, max_steps=400, v_max=2.0, w_max=2.0, init="lattice", init_spacing=1.0,
        init_fill=0.05, init_attitude=math.pi / 4,
    ),
    # SPEC 5.2: undirected ring, no side-slip (m = 1), rendezvous then attitude agreement.
    "nonholonomic": dict(
        n_agents=5, graph="ring", constraints=1, collisions=False, offsets="none",
        dt=0.05, max_steps=1200, v_max=1.0, w_max=2.0, init="lattice", init_spacing=1.0,
        init_fill=0.05, init_attitude=math.pi / 4,
    ),
    # SPEC 5.3: planar unicycles on a ring, rendezvous.
    "unicycle": dict(
        n_agents=5, graph="ring", planar=True, collisions=False, offsets="none",
        dt=0.1, max_steps=2000, v_max=1.0, w_max=2.0, init="lattice", init_spacing=1.0,
        init_fill=0.2, init_attitude=math.pi,
        eps_R=4.0,  # 5.3 agrees on positions only: a threshold above pi ignores attitudes
    ),
    # SPEC 5.4: a circle formation assembled from a wide ring, through spherical obstacles.
    "formation_obstacles": dict(
        n_agents=6, graph="ring", constraints=0, collisions=True, offsets="circle",
        formation_spacing=1.0, obstacles=[
            (2.6 * math.cos(a), 2.6 * math.sin(a), 0.0, 0.5)
            for a in (math.pi / 6, 5 * math.pi / 6, 3 * math.pi / 2)
        ],
        dt=0.05, max_steps=1200, v_max=1.0, w_max=2.0, init="ring", init_radius=5.0,
        init_jitter=0.1, init_attitude=math.pi / 4,
    ),
    # SPEC 5.4 at density: a jammed blob sorting itself into a lattice formation.
    "crowd": dict(
        n_agents=16, graph="grid", constraints=0, collisions=True, offsets="lattice",
        formation_spacing=1.0, dt=0.05, max_steps=1200, v_max=1.0, w_max=2.0, init="lattice",
        init_spacing=0.45, init_fill=0.9, init_attitude=math.pi / 4,
    ),
}


def make_config(scenario: str = "sync", **overrides) -> Config:
    """The preset ``scenario`` with ``overrides`` applied, validated (see :class:`Config`)."""
    if scenario not in SCENARIOS:
        raise KeyError(f"unknown scenario {scenario!r}; expected one of {list(SCENARIOS)}")
    return build_config(dict(SCENARIOS[scenario], **overrides), scenario=scenario)
