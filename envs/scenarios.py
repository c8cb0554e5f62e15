"""Scenario presets: named starting points for :func:`make_config`.

Each preset is a dict of config fields; its horizon (``max_steps * dt``) is long enough for the
matching analytic controller of ``baselines`` to synchronize (see docs/BASELINES.md): about twice
the worst time to sync measured over seeds 0-49 with the default gains, so that a learned policy
has slack but an episode is not mostly idle. Measured medians / worst times are noted per preset.
"""
from __future__ import annotations

import math

from .config import Config, build_config

SCENARIOS: dict = {
    # SPEC 5.1's set-up: the seed's directed example graph, holonomic bodies, rendezvous.
    # passivity: median 1.85 s, worst 2.35 s to sync (50 seeds) -> 10 s horizon.
    "sync": dict(
        n_agents=4, graph="seed_example", constraints=0, collisions=False, offsets="none",
        dt=0.05, max_steps=200, v_max=2.0, w_max=2.0, init="lattice", init_spacing=1.0,
        init_fill=0.05, init_attitude=math.pi / 4,
    ),
    # SPEC 5.2: undirected ring, no side-slip (m = 1), rendezvous then attitude agreement.
    # nonholonomic (oracle switch): median 9.4 s, worst 12.8 s (m = 1); 13.4 s / 17.95 s with
    # constraints=2 -> 40 s horizon. Failures are twisted attitude equilibria, not the horizon.
    "nonholonomic": dict(
        n_agents=5, graph="ring", constraints=1, collisions=False, offsets="none",
        dt=0.05, max_steps=800, v_max=1.0, w_max=2.0, init="lattice", init_spacing=1.0,
        init_fill=0.05, init_attitude=math.pi / 4,
    ),
    # SPEC 5.3: planar unicycles on a ring, rendezvous.
    # unicycle: median 11.1 s, worst 16.4 s (50 seeds; far below SPEC 5.3's "about 150 s",
    # which these runs do not reproduce) -> 40 s horizon.
    "unicycle": dict(
        n_agents=5, graph="ring", planar=True, collisions=False, offsets="none",
        dt=0.1, max_steps=400, v_max=1.0, w_max=2.0, init="lattice", init_spacing=1.0,
        init_fill=0.2, init_attitude=math.pi,
        eps_R=4.0,  # 5.3 agrees on positions only: a threshold above pi ignores attitudes
    ),
    # SPEC 5.4: a circle formation assembled from a wide ring, through spherical obstacles
    # (the straight start-to-goal line crosses an obstacle in most seeds).
    # avoidance: median 7.1 s, worst 9.2 s; nonholonomic_avoidance with constraints=1: 12.3 s /
    # 15.5 s -> 30 s horizon.
    "formation_obstacles": dict(
        n_agents=6, graph="ring", constraints=0, collisions=True, offsets="circle",
        formation_spacing=1.0, obstacles=[
            (2.6 * math.cos(a), 2.6 * math.sin(a), 0.0, 0.5)
            for a in (math.pi / 6, 5 * math.pi / 6, 3 * math.pi / 2)
        ],
        dt=0.05, max_steps=600, v_max=1.0, w_max=2.0, init="ring", init_radius=5.0,
        init_jitter=0.1, init_attitude=math.pi / 4,
    ),
    # SPEC 5.4 at density: a jammed blob sorting itself into a lattice formation.
    # v_max = 0.5: the start has gaps d - r down to 0.025; at v_max = 1 one ZOH step (0.05) is
    # longer than that and V_c rose in a step by up to 2 % (11 of 20 seeds); at 0.5 it rose in 7 of
    # 300 seeds, by at most 0.2 % of V_c(0) (none at dt / 2), and the time to sync barely changed
    # (median 8.9 s vs 8.2 s).
    # avoidance: median 8.9 s, worst 10.8 s; nonholonomic_avoidance with constraints=1: 20.4 s /
    # 28.4 s, constraints=2: 25.9 s / 30.6 s (42/50 succeed: twisted equilibria) -> 60 s horizon
    # (docs/BASELINES.md).
    "crowd": dict(
        n_agents=16, graph="grid", constraints=0, collisions=True, offsets="lattice",
        formation_spacing=1.0, dt=0.05, max_steps=1200, v_max=0.5, w_max=2.0, init="lattice",
        init_spacing=0.45, init_fill=0.9, init_attitude=math.pi / 4,
    ),
    # SPEC 5.4's deadlock, on purpose: two bodies must swap places through the gap that four
    # spheres (radius 5, surfaces 0.62 from the x-axis, just beyond R = 0.6, so that the
    # formation on the axis feels no sphere) leave around the axis. They start on the axis in
    # random order; in the wrong order they meet head-on and the avoidance law stops them at
    # d = 0.551, where the pull 0.4 (0.8 + 0.551) balances the repulsion and the spheres hold
    # them on the axis. avoidance: 27/50 succeed (median 3.25 s); the other 23 are the
    # wrong-order starts, and 21 of them are still stuck at 4x the horizon (passivity collides
    # in all 23). A way past exists (opposite diagonal lanes) -> 10 s horizon.
    "gap_swap": dict(
        n_agents=2, graph="complete", graph_weight=0.4, constraints=0, collisions=True,
        offsets="circle", formation_spacing=0.8, obstacles=[
            (0.0, 5.62, 0.0, 5.0), (0.0, -5.62, 0.0, 5.0), (0.0, 0.0, 5.62, 5.0),
            (0.0, 0.0, -5.62, 5.0)],
        dt=0.05, max_steps=200, v_max=1.0, w_max=2.0, init="lattice", init_spacing=0.3,
        init_fill=0.02, init_jitter=0.1, init_attitude=math.pi / 4,
    ),
}


def make_config(scenario: str = "sync", **overrides) -> Config:
    """The preset ``scenario`` with ``overrides`` applied, validated (see :class:`Config`)."""
    if not isinstance(scenario, str):
        raise TypeError(f"scenario must be a name (a str), one of {list(SCENARIOS)}; got "
                        f"{scenario!r}")
    if scenario not in SCENARIOS:
        raise KeyError(f"unknown scenario {scenario!r}; expected one of {list(SCENARIOS)}")
    return build_config(dict(SCENARIOS[scenario], **overrides), scenario=scenario)
