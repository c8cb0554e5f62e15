"""Parameter sharing across sizes: each shipped policy and its baseline at other n_agents."""
import json, sys
from baselines.evaluate import evaluate
from baselines.safety import SafetyFilter
from training import load_policy, shipped_policies
from envs.scenarios import make_config
sizes = {"nonholonomic_m1": [3, 8, 12], "nonholonomic_m2": [3, 8, 12],
         "formation_obstacles": [8, 10], "crowd": [25, 36]}
out = {}
for name, ns in sizes.items():
    sc, ov, path, base = shipped_policies()[name]
    for n in [None] + ns:
        o = dict(ov) if n is None else dict(ov, n_agents=n)
        cfg = make_config(sc, **o)
        filt = cfg.collisions or len(cfg.obstacles)
        f = (lambda env: SafetyFilter(env, load_policy(path, env))) if filt else (lambda env: load_policy(path, env))
        row = {}
        for label, pol in (("learned" + (" + filter" if filt else ""), f), (base, base)):
            s = evaluate(sc, pol, range(20), overrides=o, record=False).summary
            row[label] = {k: s[k] for k in ("success_rate", "collision_rate", "time_to_sync_median", "effort_per_body_mean")}
        out[f"{name} n={cfg.n_agents}"] = row
        print(name, cfg.n_agents, json.dumps(row), flush=True)
json.dump(out, open("docs/results/learned/transfer.json", "w"), indent=1)
