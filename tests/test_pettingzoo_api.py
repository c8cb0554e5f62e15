"""PettingZoo's own conformance suite (``pettingzoo.test``) over many configurations (MPE2 style).

Every combination runs ``parallel_api_test``, ``parallel_seed_test``, ``api_test`` and
``seed_test`` on the AEC env, ``max_cycles_test`` (through a module shim: it calls
``mod.parallel_env(max_cycles=...)`` / ``mod.env(max_cycles=...)``) and ``state_test``; a subset
runs ``render_test`` once ``envs/render.py`` exists. Action spaces are seeded and the first reset
is seeded, so every run here is reproducible. Warnings are errors, except pettingzoo's notes about
infinite bounds (relative positions are unbounded) and the unknown ``{"options": 1}`` it passes.
"""
from __future__ import annotations

import math
import os
import types

import numpy as np
import pytest
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
    seed_test,
    state_test,
)

from envs import SCENARIOS, rigid_body_sync_v0
from envs.core.graph import SEED_LAPLACIAN, Graph

os.environ.setdefault("MPLBACKEND", "Agg")  # "human" rendering on a headless machine

pytestmark = [
    pytest.mark.filterwarnings("error"),
    pytest.mark.filterwarnings("ignore:.*observation space value is -?infinity"),
    pytest.mark.filterwarnings("ignore:.*state space value is -?infinity"),
    pytest.mark.filterwarnings(r"ignore:reset. ignoring unknown options \['options'\]"),
    # mixed constraints per body give bodies different action sizes on purpose (SPEC 4);
    # pettingzoo >= 1.28 warns about it
    pytest.mark.filterwarnings("ignore:Agents have different action space sizes"),
]

HORIZON = 12  # max_steps: short episodes, so every test also sees truncation and a reset
CYCLES = HORIZON + 5

_DIRECTED_CYCLE = np.roll(np.eye(5), 1, axis=1) * [1.0, 2.0, 0.5, 1.5, 3.0]
_CIRCLE6 = [(2.0 * math.cos(a), 2.0 * math.sin(a), 0.0) for a in np.arange(6) * math.pi / 3]

COMBOS = {
    # every preset as shipped
    **{f"scenario-{s}": dict(scenario=s) for s in SCENARIOS},
    # group sizes
    "n2-line": dict(scenario="nonholonomic", n_agents=2, graph="line"),
    "n3-m2": dict(scenario="nonholonomic", n_agents=3, constraints=2),
    "n9-unicycle": dict(scenario="unicycle", n_agents=9),
    "n20-crowd": dict(scenario="crowd", n_agents=20),
    "n12-formation": dict(scenario="formation_obstacles", n_agents=12),
    # every named graph, a directed weight matrix, a graph from a Laplacian
    **{f"graph-{g}": dict(scenario="nonholonomic", n_agents=6, graph=g)
       for g in ("ring", "complete", "line", "star", "grid")},
    "graph-seed_example-m1": dict(scenario="sync", graph="seed_example", constraints=1),
    "graph-directed-matrix": dict(scenario="nonholonomic", graph=_DIRECTED_CYCLE),
    "graph-from-laplacian": dict(scenario="sync", graph=Graph.from_laplacian(SEED_LAPLACIAN),
                                 graph_weight=3.0),
    # constraints: each m, and mixed per body
    **{f"m{m}": dict(scenario="sync", constraints=m) for m in (0, 1, 2)},
    "m-mixed": dict(scenario="nonholonomic", constraints=[0, 1, 2, 1, 2]),
    "m-mixed-avoidance": dict(scenario="formation_obstacles", constraints=[2, 1, 0, 0, 1, 2]),
    # planar
    "planar-obstacles": dict(scenario="unicycle", collisions=True, offsets="circle",
                             obstacles=[(3.0, 0.0, 0.0, 0.5), (-3.0, 1.0, 0.0, 0.7)]),
    "planar-reference": dict(scenario="unicycle", v_c=(0.3, -0.1, 0.0), w_c=(0.0, 0.0, 0.2)),
    # obstacles: dict form, more obstacles than slots, none observed
    "obstacles-dict": dict(scenario="nonholonomic", constraints=0, sensing_radius=3.0,
                           obstacles={"centres": [[0.5, 0.5, 0.5], [-1.0, 1.0, 0.0]],
                                      "radii": [0.3, 0.4]}),
    "obstacles-many": dict(scenario="formation_obstacles", n_obstacle_slots=2, sensing_radius=4.0,
                           obstacles=[(8.0 * math.cos(a), 8.0 * math.sin(a), 0.0, 0.5)
                                      for a in np.linspace(0, 2 * math.pi, 10, endpoint=False)]),
    "no-nearby-no-obstacle-slots": dict(scenario="formation_obstacles", n_nearby=0,
                                        n_obstacle_slots=0),
    # offsets: names and an array
    "offsets-circle": dict(scenario="nonholonomic", offsets="circle", collisions=True),
    "offsets-lattice": dict(scenario="crowd", n_agents=10, formation_spacing=0.8),
    "offsets-array": dict(scenario="formation_obstacles", offsets=_CIRCLE6, init_radius=6.0),
    # reward modes (with effort and a large penalty)
    **{f"reward-{mode}": dict(scenario="formation_obstacles", reward_mode=mode,
                              effort_weight=0.1, collision_penalty=1e4)
       for mode in ("potential", "progress", "global", "log_progress")},
    # collisions on/off at density
    "collisions-on": dict(scenario="crowd", n_agents=10, collisions=True),
    "collisions-off": dict(scenario="crowd", n_agents=10, collisions=False),
    # reference motion and unusual numbers
    "reference-motion": dict(scenario="formation_obstacles", v_c=(0.5, 0.0, 0.2),
                             w_c=(0.1, -0.2, 0.3)),
    "fast-coarse": dict(scenario="sync", dt=0.5, v_max=5.0, w_max=10.0, u_cap=1e6),
}

RENDERED = ["scenario-" + s for s in SCENARIOS] + ["planar-obstacles", "m-mixed"]


def _kwargs(name, **extra):
    return dict(COMBOS[name], max_steps=HORIZON, **extra)


def _seed_spaces(env, base=0):
    for i, agent in enumerate(env.possible_agents):
        env.action_space(agent).seed(base + i)
    return env


def _parallel(name, **extra):
    return _seed_spaces(rigid_body_sync_v0.parallel_env(**_kwargs(name, **extra)))


def _aec(name, **extra):
    return _seed_spaces(rigid_body_sync_v0.env(**_kwargs(name, **extra)))


@pytest.mark.parametrize("name", list(COMBOS))
def test_parallel_api(name):
    parallel_api_test(_parallel(name), num_cycles=CYCLES)


@pytest.mark.parametrize("name", list(COMBOS))
def test_parallel_seed(name):
    parallel_seed_test(lambda: _parallel(name), num_cycles=CYCLES)


@pytest.mark.parametrize("name", list(COMBOS))
def test_aec_api(name):
    api_test(_aec(name), num_cycles=CYCLES)


@pytest.mark.parametrize("name", list(COMBOS))
def test_aec_seed(name):
    seed_test(lambda: _aec(name), num_cycles=CYCLES)


@pytest.mark.parametrize("name", list(COMBOS))
def test_state(name):
    aec = _aec(name)
    aec.reset(seed=0)
    state_test(aec, _parallel(name), num_cycles=5)


def _max_cycles_module(name):
    """``max_cycles_test`` builds its own envs: hand it constructors that seed them. Bodies move
    slowly so that no collision ends an episode before the horizon under test."""
    base = {k: v for k, v in COMBOS[name].items() if k != "max_steps"}
    base["v_max"] = 1e-3

    def parallel_env(**kw):
        env = _seed_spaces(rigid_body_sync_v0.parallel_env(**dict(base, **kw)))
        env.reset(seed=0)
        return env

    def env(**kw):
        aec = _seed_spaces(rigid_body_sync_v0.env(**dict(base, **kw)))
        aec.reset(seed=0)
        return aec

    return types.SimpleNamespace(parallel_env=parallel_env, env=env)


@pytest.mark.parametrize("name", list(COMBOS))
def test_max_cycles(name):
    max_cycles_test(_max_cycles_module(name))


def test_max_cycles_is_an_alias_of_max_steps():
    a = rigid_body_sync_v0.parallel_env("crowd", max_cycles=9)
    b = rigid_body_sync_v0.env("crowd", max_cycles=9)
    assert a.config.max_steps == b.unwrapped.config.max_steps == 9


def test_the_module_entry_points_follow_pettingzoo():
    """``env`` is the order-enforced AEC of ``parallel_env``; metadata names the env."""
    par = rigid_body_sync_v0.parallel_env()
    aec = rigid_body_sync_v0.env()
    assert isinstance(par, rigid_body_sync_v0.raw_env)
    assert type(aec.unwrapped) is rigid_body_sync_v0.raw_env
    assert par.metadata["name"] == "rigid_body_sync_v0" == aec.metadata["name"]
    assert set(par.metadata["render_modes"]) == {"human", "rgb_array"}
    assert par.metadata["is_parallelizable"]
    assert par.possible_agents == [f"body_{i}" for i in range(4)] == aec.possible_agents
    assert par.config.scenario == "sync"


@pytest.mark.parametrize("name", RENDERED)
def test_render(name):
    def env_fn(render_mode):
        return rigid_body_sync_v0.env(render_mode=render_mode, **_kwargs(name))

    render_test(env_fn)
