"""Random valid configurations, seeds and policies (scripted or random): every observation is
finite and inside its space, every reward and info value finite, every action accepted. Seeded, so
a failure reproduces; the configurations are drawn, not chosen."""
import math
import warnings

import numpy as np
import pytest

import baselines
from envs import SCENARIOS, rigid_body_sync_v0

GRAPHS = ["ring", "complete", "line", "star", "grid"]


def draw_config(rng):
    sc = str(rng.choice(list(SCENARIOS)))
    kw = {"max_steps": int(rng.integers(5, 40))}
    n = int(rng.integers(2, 40))
    if sc != "sync" or rng.random() < 0.5:
        kw.update(n_agents=n, graph=str(rng.choice(GRAPHS)))
    n = kw.get("n_agents", SCENARIOS[sc]["n_agents"])
    if sc != "unicycle" and rng.random() < 0.4:
        kw["constraints"] = [int(x) for x in rng.integers(0, 3, n)]
    if rng.random() < 0.4:
        kw["reward_mode"] = str(rng.choice(["potential", "progress", "global", "log_progress"]))
    if rng.random() < 0.3:
        kw["dt"] = float(rng.uniform(0.01, 0.3))
    if rng.random() < 0.3:
        kw["v_max"] = float(rng.uniform(0.1, 5.0))
    if sc != "unicycle" and rng.random() < 0.2:
        kw["v_c"] = tuple(float(x) for x in rng.normal(size=3) * 0.3)
    return sc, kw


@pytest.mark.parametrize("draw", range(40))
def test_random_config_stays_finite_and_in_its_spaces(draw):
    rng = np.random.default_rng(7_000 + draw)
    sc, kw = draw_config(rng)
    try:
        env = rigid_body_sync_v0.parallel_env(sc, **kw)
    except (ValueError, KeyError):
        pytest.skip(f"drawn config invalid by design: {sc} {kw}")
    policies = baselines.applicable(env)
    obs, infos = env.reset(seed=int(rng.integers(2**31)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        k = 0
        while env.agents:
            if policies and rng.random() < 0.7:
                actions = policies[k % len(policies)].act(obs, infos)
            else:
                actions = {a: env.action_space(a).sample() * 3 for a in env.agents}
            for a, act in actions.items():
                assert act.shape == env.action_space(a).shape
            obs, rew, term, trunc, infos = env.step(actions)
            for a in obs:
                assert env.observation_space(a).contains(obs[a]), (sc, kw, a)
                assert math.isfinite(rew[a]), (sc, kw, a)
                assert all(math.isfinite(float(v)) for v in infos[a].values()), (sc, kw, a)
            k += 1
    assert k <= kw["max_steps"]
