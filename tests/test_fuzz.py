"""Fuzz the contract (issue 7, "Done when"): drawn configs, reset options, seeds, actions and
policy observations, a mix of valid and hostile values. Every rejection is a ValueError, KeyError
or TypeError naming the field or the body, and leaves the env as it was (poses, step count,
twists, live agents and rng) and usable; every output is finite and inside its space.

A seeded generator, so any failure reproduces from its case number: ``RBS_FUZZ_CASES`` cases
(default 300; e.g. ``RBS_FUZZ_CASES=20000`` for a long run) from ``RBS_FUZZ_SEED`` (default 0).
"""
from __future__ import annotations

import math
import os
import re
import warnings

import numpy as np
import pytest

import baselines
from envs import SCENARIOS, rigid_body_sync_v0
from envs.config import FIELD_NAMES

CASES = int(os.environ.get("RBS_FUZZ_CASES", "300"))
SEED = int(os.environ.get("RBS_FUZZ_SEED", "0"))
REJECTED = (ValueError, KeyError, TypeError)
NAN, INF = math.nan, math.inf


# ---------------------------------------------------------------------- drawing values
def _vec(rng, scale=1.0):
    return tuple(float(x) for x in rng.normal(size=3) * scale)


def _matrix(rng, n):
    """A strongly connected weight matrix: a ring plus random extra arcs."""
    W = np.zeros((n, n))
    W[np.arange(n), (np.arange(n) + 1) % n] = rng.uniform(0.2, 3.0, n)
    extra = rng.random((n, n)) < 0.2
    W[extra] = rng.uniform(0.1, 2.0, extra.sum())
    np.fill_diagonal(W, 0.0)
    return W


def _positive(lo, hi):
    return lambda rng, n: float(rng.uniform(lo, hi))


NUMBER_HOSTILE = [0.0, -1.0, NAN, INF, -INF, "0.5", True, 1e300, 10**400, 1 + 1j,
                  np.complex128(0.5), np.array([0.5]), None, [1.0]]

# field -> (valid draw (rng, n) -> value, hostile values)
FIELDS = {
    "n_agents": (lambda rng, n: int(rng.integers(2, 30)) if rng.random() < 0.9 else
                 int(rng.integers(49, 80)),  # above 48: the cell-grid neighbour search
                 [0, 1, -5, 2.5, True, "5", 10**30, 2**63, None]),
    "graph": (lambda rng, n: str(rng.choice(["ring", "complete", "line", "star", "grid"])),
              [{"a": 1}, "hexagon", np.array("ring"), None, 3,
               lambda n: np.roll(np.eye(n + 1), 1, axis=1),  # one body too many
               lambda n: (np.ones((n, n)) - np.eye(n)) * (1 + 1j),
               lambda n: (np.ones((n, n)) - np.eye(n)) * 1e300,
               lambda n: (np.ones((n, n)) - np.eye(n)) * float(np.finfo(np.float32).max) * 2,
               lambda n: -(np.ones((n, n)) - np.eye(n)), lambda n: np.full((n, n), NAN),
               lambda n: np.eye(n)]),
    "graph_weight": (_positive(0.1, 5.0), NUMBER_HOSTILE),
    "constraints": (lambda rng, n: int(rng.integers(0, 3)),
                    [3, -1, 1.5, True, "1", lambda n: [0] * (n + 1), {"m": 1}]),
    "planar": (lambda rng, n: bool(rng.random() < 0.3), [1, "yes", None, np.array(True)]),
    "obstacles": (lambda rng, n: [(*_vec(rng, 4.0), float(rng.uniform(0.2, 1.0)))
                                  for _ in range(int(rng.integers(0, 4)))],
                  [[(0, 0, 0, -1.0)], [(1, 2, 3)], [(NAN, 0, 0, 1)], "abc",
                   [(0, 0, 0, 1e4)],  # valid, but no start fits (items 14, 18)
                   [(1e12, 0, 0, 1)], [(0, 0, 0, 1 + 1j)], {"centres": [[1, 2, 3, 4]]},
                   {"centres": [[1, 2, 3]], "radii": ["1"]}]),
    "offsets": (lambda rng, n: str(rng.choice(["none", "circle", "lattice"])),
                ["hexagon", np.array("circle"), lambda n: np.zeros((n + 1, 3)),
                 lambda n: np.full((n, 3), INF), lambda n: np.zeros((n, 3)) + 1j]),
    "formation_spacing": (_positive(0.3, 3.0), NUMBER_HOSTILE),
    "collision_radius": (_positive(0.05, 0.3), NUMBER_HOSTILE),
    "avoidance_radius": (_positive(0.4, 1.2), NUMBER_HOSTILE + [0.01]),
    "collisions": (lambda rng, n: bool(rng.random() < 0.5), [1, "on", None]),
    "sensing_radius": (_positive(1.2, 4.0), [x for x in NUMBER_HOSTILE if x is not None]
                       + [0.1]),
    "n_nearby": (lambda rng, n: int(rng.integers(0, 20)) if rng.random() < 0.8 else
                 10 ** int(rng.integers(2, 31)),  # capped at n - 1
                 [-1, 1.5, "2", True, np.float64(3)]),
    "n_obstacle_slots": (lambda rng, n: int(rng.integers(0, 6)), [-1, 0.5, 10**30, "1"]),
    "dt": (_positive(0.01, 0.2), NUMBER_HOSTILE + [1e200]),
    "max_steps": (lambda rng, n: int(rng.integers(1, 30)),
                  [0, -3, 10.5, "10", True, 2**63, 2**64 - 1, 10**30]),
    "v_max": (_positive(0.1, 3.0), NUMBER_HOSTILE + [1e12]),
    "w_max": (_positive(0.1, 3.0), NUMBER_HOSTILE + [1e5]),
    "v_c": (lambda rng, n: _vec(rng, 0.3), [(1, 2), (NAN, 0, 0), "abc", [1, [2], 3],
                                            (1e300, 0, 0), (1j, 0, 0)]),
    "w_c": (lambda rng, n: _vec(rng, 0.3), [(1, 2, 3, 4), (0, INF, 0), None]),
    "c_att": (_positive(0.0, 3.0), NUMBER_HOSTILE[1:]),
    "reward_mode": (lambda rng, n: str(rng.choice(["potential", "progress", "global",
                                                   "log_progress"])),
                    ["reward", None, 0, np.array("potential"), np.array(["global"])]),
    "log_progress_c": (_positive(1e-4, 1e-1), NUMBER_HOSTILE),
    "reward_scale": (_positive(0.1, 10.0), NUMBER_HOSTILE),
    "effort_weight": (_positive(0.0, 1.0), NUMBER_HOSTILE[1:]),
    "collision_penalty": (_positive(0.0, 200.0), NUMBER_HOSTILE[1:]),
    "u_cap": (_positive(1.0, 1e3), NUMBER_HOSTILE),
    "eps_p": (_positive(0.01, 1.0), NUMBER_HOSTILE),
    "eps_R": (_positive(0.01, 1.0), NUMBER_HOSTILE),
    "init": (lambda rng, n: str(rng.choice(["lattice", "ring"])),
             ["grid", None, np.array("ring"), np.array(["lattice", "ring"])]),
    "init_center": (lambda rng, n: _vec(rng, 2.0), [(1.0, 2.0), "origin", (1e160, 0, 0)]),
    "init_spacing": (_positive(0.6, 2.0), NUMBER_HOSTILE + [1e9]),  # 1e9: item 18
    "init_fill": (_positive(0.05, 1.0), NUMBER_HOSTILE + [1.5, 1e-9]),
    "init_radius": (_positive(2.0, 8.0), NUMBER_HOSTILE + [1e-3]),  # 1e-3: item 18
    "init_jitter": (_positive(0.0, 0.45), NUMBER_HOSTILE[1:] + [0.5]),
    "init_attitude": (_positive(0.0, math.pi), NUMBER_HOSTILE[1:] + [4.0]),
}


def draw_config(rng):
    """``(scenario, overrides, hostile field names)``: 0-4 overrides, a quarter of them hostile,
    sometimes a misspelt field name."""
    scenario = str(rng.choice(list(SCENARIOS)))
    n = int(SCENARIOS[scenario]["n_agents"])
    kw = {"max_steps": int(rng.integers(2, 12))}
    hostile = []
    for name in map(str, rng.choice(list(FIELDS), size=int(rng.integers(0, 5)), replace=False)):
        valid, bad = FIELDS[name]
        if rng.random() < 0.25:
            value = bad[int(rng.integers(len(bad)))]
            kw[name] = value(n) if callable(value) else value
            hostile.append(name)
        else:
            kw[name] = valid(rng, n)
            if name == "n_agents":
                n = kw[name]
    if rng.random() < 0.03:
        kw["colisions"] = True  # a typo: a KeyError with a suggestion
        hostile.append("colisions")
    return scenario, kw, hostile


def _fails_at_reset(field, value) -> bool:
    """A hostile value that a config may take, refused only when a start cannot be drawn."""
    return (field, repr(value)) in {("obstacles", repr([(0, 0, 0, 1e4)])),
                                    ("init_spacing", "1000000000.0"), ("init_radius", "0.001")}


# ---------------------------------------------------------------------- the contract
_FIELD_WORDS = re.compile(r"\b(" + "|".join(FIELD_NAMES + ("colisions", "max_cycles")) + r")\b")


def assert_names_a_field(err):
    msg = str(err)
    assert _FIELD_WORDS.search(msg), f"{type(err).__name__} names no config field: {msg}"


def snapshot(env):
    u = env.unwrapped
    p, R = u.poses()
    rng = getattr(u, "_np_random", None)
    return p, R, u.num_steps, u.twists, list(u.agents), \
        None if rng is None else rng.bit_generator.state


def assert_unchanged(before, after):
    for a, b in zip(before, after):
        if isinstance(a, np.ndarray):
            assert np.array_equal(a, b)
        else:
            assert a == b


def assert_outputs_in_spaces(env, obs, rew, term, trunc, infos):
    for a in obs:
        space = env.observation_space(a)
        assert np.isfinite(obs[a]).all(), (a, obs[a])
        assert space.contains(obs[a]), (a, obs[a][~((space.low <= obs[a])
                                                    & (obs[a] <= space.high))])
        assert math.isfinite(rew[a]), (a, rew[a])
        assert isinstance(term[a], bool) and isinstance(trunc[a], bool)
        assert all(math.isfinite(float(v)) for v in infos[a].values()), (a, infos[a])


def rejected(call, env, words):
    """``call()`` raises one of :data:`REJECTED` mentioning one of ``words``; the env is as it
    was."""
    before = snapshot(env)
    with pytest.raises(REJECTED) as err:
        call()
    msg = str(err.value)
    assert any(w in msg for w in words), f"none of {words} in {msg!r}"
    assert_unchanged(before, snapshot(env))


# ---------------------------------------------------------------------- hostile input
def hostile_action(rng, env):
    """``(actions, words one of which the error must contain)``."""
    agents = env.agents
    acts = {a: env.action_space(a).sample() for a in agents}
    a = agents[int(rng.integers(len(agents)))]
    k = env.action_space(a).shape[0]
    kind = int(rng.integers(9))
    if kind == 0:
        acts[a] = np.r_[np.zeros(k - 1), NAN]
    elif kind == 1:
        acts[a] = np.full(k, INF)
    elif kind == 2:
        acts[a] = np.zeros(k + int(rng.choice([-1, 1])))
    elif kind == 3:
        acts[a] = ["0.5"] * k
    elif kind == 4:
        acts[a] = np.zeros(k) + 1j
    elif kind == 5:
        acts[a] = None
    elif kind == 6:
        del acts[a]
    elif kind == 7:
        acts["body_999"] = np.zeros(k)
        return acts, ["body_999"]
    else:
        return list(acts.values()), ["must be a dict"]
    return acts, [a]


def hostile_reset(rng, env):
    """``(kwargs for reset, words)``."""
    cfg = env.unwrapped.config
    n = cfg.n_agents
    p, R = env.unwrapped.poses()
    i = int(rng.integers(n))
    kind = int(rng.integers(8))
    if kind == 0:
        seed = [-1, True, 1.5, "3", -(2**70), np.float64(2.0)][int(rng.integers(6))]
        return {"seed": seed}, ["seed"]
    if kind == 1:
        p[i, int(rng.integers(3))] = [NAN, INF, 1e160][int(rng.integers(3))]
        return {"options": {"positions": p}}, [f"body_{i}"]
    if kind == 2:
        R[i] = R[i] * 1.01
        return {"options": {"rotations": R}}, [f"body_{i}"]
    if kind == 3:
        return {"options": {"positions": p[:-1]}}, ["positions"]
    if kind == 4:
        return {"options": {"positions": p + 1j}}, ["positions"]
    if kind == 5:
        return {"options": [1, 2]}, ["options"]
    if kind == 6:
        return {"options": {"positons": p}}, ["positons"]
    if cfg.collisions:  # overlap is an error only when it counts as a collision (item 19)
        j = (i + 1) % n
        p[j] = p[i]
        return {"options": {"positions": p}}, [f"body_{min(i, j)}"]
    return {"seed": -5}, ["seed"]


def hostile_observations(rng, obs):
    """``(observations, words)`` for a policy's ``act``."""
    agents = list(obs)
    a = agents[int(rng.integers(len(agents)))]
    bad = {b: o.copy() for b, o in obs.items()}
    kind = int(rng.integers(6))
    if kind == 0:
        bad[a][int(rng.integers(bad[a].size))] = [NAN, INF, -INF][int(rng.integers(3))]
    elif kind == 1:
        bad[a] = bad[a][:-1]
    elif kind == 2:
        bad[a] = "far"
    elif kind == 3:
        bad[a] = bad[a] + 1j
    elif kind == 4:
        bad["body_999"] = bad[a]
        return bad, ["body_999"]
    else:
        return list(bad.values()), ["must be a dict"]
    return bad, [a]


def _rendezvous_start(env):
    """Without collisions, the synchronized state itself (all bodies at one point, one attitude)
    is a valid start unless it is inside an obstacle (item 19); its ``reset`` output, or
    ``None`` where an obstacle is in the way."""
    cfg = env.unwrapped.config
    p = np.zeros((cfg.n_agents, 3))
    p[:] = [40.0, 40.0, 0.0]  # away from the drawn obstacles
    if np.any(np.linalg.norm(cfg.obstacle_centres - p[0], axis=-1)
              <= cfg.obstacle_radii + cfg.collision_radius):
        return None
    try:
        return env.reset(options={"positions": p,
                                  "rotations": np.repeat(np.eye(3)[None], len(p), 0)})
    except ValueError as err:
        pytest.xfail(f"item 19 (a rendezvous start without collisions refused): {err}")


# ---------------------------------------------------------------------- one case
def _policies(env):
    return baselines.applicable(env)


@pytest.mark.parametrize("case", range(CASES))
def test_fuzz_case(case):
    rng = np.random.default_rng([SEED, case])
    scenario, kw, hostile = draw_config(rng)
    try:
        env = rigid_body_sync_v0.parallel_env(scenario, **kw)
    except REJECTED as err:
        assert_names_a_field(err)
        return
    hostile = [h for h in hostile if not _fails_at_reset(h, kw[h])]
    assert not hostile, f"accepted hostile {[(h, kw[h]) for h in hostile]}"
    try:
        obs, infos = env.reset(seed=int(rng.integers(2**31)))
    except ValueError as err:
        if not _FIELD_WORDS.search(str(err)):
            pytest.xfail(f"item 18 (reset fails naming no field): {err}")
        return
    if not env.unwrapped.config.collisions and rng.random() < 0.1:
        obs, infos = _rendezvous_start(env) or (obs, infos)
    policies = _policies(env)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # pettingzoo's mixed-action-size warning and the like
        while env.agents:
            roll = rng.random()
            if roll < 0.25:
                acts, words = hostile_action(rng, env)
                rejected(lambda: env.step(acts), env, words)
            elif roll < 0.35:
                options, words = hostile_reset(rng, env)
                rejected(lambda: env.reset(**options), env, words)
            elif roll < 0.5 and policies:
                policy = policies[int(rng.integers(len(policies)))]
                bad, words = hostile_observations(rng, obs)
                rejected(lambda: policy.act(bad, infos), env, words)
            if policies and rng.random() < 0.6:
                acts = policies[int(rng.integers(len(policies)))].act(obs, infos)
                for a, act in acts.items():
                    assert env.action_space(a).contains(act), (a, act)
            else:
                acts = {a: env.action_space(a).sample() * float(rng.choice([1.0, 3.0, 1e6]))
                        for a in env.agents}
            out = env.step(acts)
            assert_outputs_in_spaces(env, *out)
            obs, infos = out[0], out[4]
