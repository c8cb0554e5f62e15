"""Parameter sharing across sizes: each shipped policy and its baseline at other n_agents, 20
seeds each (docs/RESULTS.md). Writes ``--out`` (default ``docs/results/learned/transfer.json``),
refused if it exists unless ``--overwrite``, checked before the minutes of work and written
whole (strict JSON) at the end; each row's figures go to stderr as it finishes (an interrupted
run writes nothing).

    python docs/results/learned/transfer.py --out runs/transfer.json
"""
import argparse
import json
import os
import sys

from baselines.evaluate import evaluate
from baselines.output import OutputError, check_out_file, write_atomic
from baselines.report import strict_json
from baselines.safety import SafetyFilter
from envs.scenarios import make_config
from training import load_policy, shipped_policies

SIZES = {"nonholonomic_m1": [3, 8, 12], "nonholonomic_m2": [3, 8, 12],
         "formation_obstacles": [8, 10], "crowd": [25, 36]}
FIELDS = ("success_rate", "collision_rate", "time_to_sync_median", "effort_per_body_mean")


def measure() -> dict:
    out = {}
    for name, ns in SIZES.items():
        sc, ov, path, base = shipped_policies()[name]
        for n in [None, *ns]:
            o = dict(ov) if n is None else dict(ov, n_agents=n)
            cfg = make_config(sc, **o)
            filt = cfg.collisions or len(cfg.obstacles)
            if filt:
                def f(env, path=path):
                    return SafetyFilter(env, load_policy(path, env))
            else:
                def f(env, path=path):
                    return load_policy(path, env)
            row = {}
            for label, pol in (("learned" + (" + filter" if filt else ""), f), (base, base)):
                s = evaluate(sc, pol, range(20), overrides=o, record=False).summary
                row[label] = {k: s[k] for k in FIELDS}
            out[f"{name} n={cfg.n_agents}"] = row
            print(name, cfg.n_agents, json.dumps(row), file=sys.stderr, flush=True)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "transfer.json"))
    ap.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    args = ap.parse_args(argv)
    try:
        check_out_file(args.out, args.overwrite)
    except OutputError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    try:
        rows = measure()
    except KeyboardInterrupt:
        print(f"interrupted: {args.out} not written", file=sys.stderr)
        return 130
    write_atomic(args.out, strict_json(rows, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    from baselines.cli import run_main

    sys.exit(run_main(main))
