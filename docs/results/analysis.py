"""Failure measurements quoted in docs/BASELINES.md that the results table does not show.

Run from the repository root::

    python docs/results/analysis.py [--episodes 50] [--out FILE] [--overwrite]

Uses the public harness (:func:`baselines.evaluate.run_episode`), the env's poses and (item 4) the
policy's own 5.4 velocity and switch state; writes ``--out`` (default
``docs/results/analysis.json``, the committed copy) as strict JSON, whole or not at all, then
prints it. An existing ``--out`` is refused before any episode runs (exit 2, one line) unless
``--overwrite``. Seeds 0 .. episodes - 1, preset configs, except where an item pins one.

1. SPEC 5.2 twisted equilibria: for every failing seed of the two-step laws (:data:`TWISTED_CASES`),
   the final relative angles on the graph's edges, how parallel the edges' world-frame rotation
   axes are (|cos| between each axis and the first one) and whether e_R still moves (last 1 s).
2. SPEC 5.3 spinning after rendezvous: effort before and after the time to sync, the mean yaw
   rate |w| over the last 10 s, and |delta| (e_p) there.
3. The ``nearby`` slot cap: in ``crowd`` under ``avoidance``, the largest number of other bodies
   within the avoidance radius R of one body, against ``n_nearby``, run with ``n_nearby`` pinned
   (:data:`NEARBY_CAPS`: the former default 6, which docs/BASELINES.md section 3.8 describes, and
   the current 12), so the figures do not move with the default.
4. SPEC 5.5 at m = 2 on ``formation_obstacles``: the non-stalled failures (a body held at an
   obstacle by balanced attraction and repulsion, spinning; see :func:`balance_spin`).
5. SPEC 5.4 V_c rises at the preset dt (``avoidance`` on ``formation_obstacles`` and ``crowd``,
   and on ``crowd`` with the former six ``nearby`` slots): the step of the largest rise, its size
   relative to V_c(0) and the clearance then.

Every item run on ``crowd`` records the ``n_nearby`` it ran with.
"""
from __future__ import annotations

import argparse
import math
import os
import sys

import numpy as np

import baselines
from baselines.base import consensus_term
from baselines.cli import run_main
from baselines.episode_metrics import summarize, time_to_sync
from baselines.evaluate import run_episode
from baselines.output import OutputError, check_out_file, write_atomic
from baselines.report import strict_json
from envs import rigid_body_sync_v0
from envs.core.so3 import log_so3, rotation_angle


def episodes(scenario, policy, seeds, keep_poses=True, **overrides):
    env = rigid_body_sync_v0.parallel_env(scenario, **overrides)
    pol = baselines.make(policy, env)
    cfg = env.unwrapped.config
    for s in seeds:
        yield cfg, run_episode(env, pol, s, keep_poses=keep_poses)
    env.close()


#: (scenario, policy, constraints m) whose failures are examined as twisted equilibria
TWISTED_CASES = (("nonholonomic", "nonholonomic", 1), ("nonholonomic", "nonholonomic", 2),
                 ("nonholonomic", "nonholonomic_local", 1), ("nonholonomic", "nonholonomic_local", 2),
                 ("formation_obstacles", "nonholonomic_avoidance", 1),
                 ("formation_obstacles", "nonholonomic_avoidance", 2),
                 ("crowd", "nonholonomic_avoidance", 1), ("crowd", "nonholonomic_avoidance", 2))


def twisted(seeds):
    out = {}
    for scenario, policy, m in TWISTED_CASES:
        fails, at_switch = [], {True: [], False: []}
        for cfg, s in episodes(scenario, policy, seeds, constraints=m):
            ok = bool(s.e_p[-1] < cfg.eps_p and s.e_R[-1] < cfg.eps_R)
            met = np.flatnonzero(s.e_p < 0.5 * cfg.eps_p)  # the oracle's switch instant
            if met.size:
                at_switch[ok].append(float(s.e_R[met[0]]))
            if ok:
                continue
            R = s.rotations[-1]
            W = cfg.graph.weights
            edges = [(i, j) for i in range(cfg.n_agents) for j in range(i + 1, cfg.n_agents)
                     if W[i, j] > 0]
            rel = [R[i].T @ R[j] for i, j in edges]
            ang = [float(rotation_angle(M)) for M in rel]
            axes = [R[i] @ log_so3(M) / max(a, 1e-12) for (i, _), M, a in zip(edges, rel, ang)]
            cos = [abs(float(a @ axes[0])) for a in axes]
            last = round(1.0 / s.dt)
            fails.append({"seed": s.seed, "final_e_R": float(s.e_R[-1]),
                          "final_e_p": float(s.e_p[-1]),
                          "edge_angle_min": min(ang), "edge_angle_max": max(ang),
                          "min_axis_cos": min(cos),
                          "e_R_ptp_last_1s": float(np.ptp(s.e_R[-last:])),
                          "e_p_ptp_last_1s": float(np.ptp(s.e_p[-last:]))})
        out[f"{scenario}/{policy} m={m}"] = {
            "failures": len(fails), "episodes": len(seeds),
            "stalled": sum(f["e_R_ptp_last_1s"] < 1e-2 for f in fails),
            # e_R when e_p first drops below eps_p / 2: SA1 (all relative angles < pi/2) at step 2?
            "e_R_at_switch_above_pi/2": {k: f"{sum(x > math.pi / 2 for x in v)}/{len(v)}"
                                         for k, v in (("synced", at_switch[True]),
                                                      ("failed", at_switch[False]))},
            "n_nearby": cfg.n_nearby, "seeds": fails}
    return out


def unicycle_spin(seeds):
    rows = []
    for cfg, s in episodes("unicycle", "unicycle", seeds):
        tts = time_to_sync(s.e_p, s.e_R, cfg.eps_p, cfg.eps_R, s.dt)
        k = round(tts / s.dt) if math.isfinite(tts) else s.steps
        n = cfg.n_agents
        yaw = np.arctan2(s.rotations[:, :, 1, 0], s.rotations[:, :, 0, 0])
        rate = np.abs(np.angle(np.exp(1j * np.diff(yaw, axis=0)))) / s.dt  # (T, n)
        last = round(10.0 / s.dt)
        rows.append({"seed": s.seed, "time_to_sync": tts,
                     "effort_per_body": float(s.effort.sum()) / n,
                     "effort_per_body_before_sync": float(s.effort[:k].sum()) / n,
                     "effort_per_body_after_sync": float(s.effort[k:].sum()) / n,
                     "mean_yaw_rate_last_10s": float(rate[-last:].mean()),
                     "e_p_end": float(s.e_p[-1])})
    keys = [k for k in rows[0] if k != "seed"]
    return {"median": {k: float(np.median([r[k] for r in rows])) for k in keys},
            "max": {k: float(np.max([r[k] for r in rows])) for k in keys},
            "after_sync_share_median": float(np.median(
                [r["effort_per_body_after_sync"] / r["effort_per_body"] for r in rows]))}


#: the ``n_nearby`` values item 3 runs ``crowd`` with: 6, the former default ``min(n - 1, 6)``
#: (docs/BASELINES.md section 3.8 quotes it), and 12, the default since (``min(n - 1, 12)``)
NEARBY_CAPS = (6, 12)
NEARBY_NOTE = ("n_nearby pinned, not the default: 6 is the former default min(n - 1, 6), which "
               "docs/BASELINES.md section 3.8 quotes; 12 is the default since, min(n - 1, 12)")


def nearby_cap(seeds, n_nearby):
    worst, over_eps, over_steps, steps, last = 0, 0, 0, 0, 0.0
    cap = n_nearby
    for cfg, s in episodes("crowd", "avoidance", seeds, n_nearby=n_nearby):
        assert cfg.n_nearby == cap, (cfg.n_nearby, cap)
        P = s.positions
        d = np.linalg.norm(P[:, :, None] - P[:, None], axis=-1)
        within = ((d < cfg.avoidance_radius).sum(axis=-1) - 1).max(axis=-1)  # (T + 1,)
        worst = max(worst, int(within.max()))
        over = within > cap
        over_eps += bool(over.any())
        over_steps += int(over.sum())
        steps += len(within)
        if over.any():
            last = max(last, float(np.flatnonzero(over)[-1] * s.dt))
    return {"n_nearby": cap, "max_within_R": worst, "episodes_over_cap": over_eps,
            "samples_over_cap": over_steps, "samples": steps, "episodes": len(seeds),
            "last_time_over_cap": last}


def balance_spin(seeds, scenario="formation_obstacles", m=2):
    """Failures of ``nonholonomic_avoidance`` whose e_R still moves: the bodies that never enter
    step 2, their 5.4 velocity |u| (attraction and repulsion balanced), their consensus pull, their
    obstacle clearance and their angular speed at the end."""
    env = rigid_body_sync_v0.parallel_env(scenario, constraints=m)
    pol = baselines.make("nonholonomic_avoidance", env)
    cfg = env.unwrapped.config
    rows = []
    for seed in seeds:
        obs, infos = env.reset(seed=seed)
        pol.reset()
        tail = []
        while env.agents:
            obs, _, _, _, infos = env.step(pol.act(obs, infos))
            tail = (tail + [infos[env.possible_agents[0]]["attitude_error"]])[-round(1 / cfg.dt):]
        if infos[env.possible_agents[0]]["synchronized"] or np.ptp(tail) < 1e-2:
            continue
        ob = np.stack([obs[a] for a in env.possible_agents]).astype(float)
        u = pol.velocity(ob)
        pull = np.linalg.norm(consensus_term(pol.layout, ob), axis=-1)
        p, _ = env.unwrapped.poses()
        ds = (np.linalg.norm(p[:, None] - cfg.obstacle_centres[None], axis=-1)
              - cfg.obstacle_radii).min(axis=1)
        w = np.linalg.norm(env.unwrapped.twists[:, 3:], axis=1)
        for i in np.flatnonzero(~pol.switch.step2):
            rows.append({"seed": seed, "body": int(i), "u_norm": float(np.linalg.norm(u[i])),
                         "consensus_pull": float(pull[i]),
                         "obstacle_distance_from_surface": float(ds[i]),
                         "angular_speed": float(w[i])})
    env.close()
    return {"scenario": scenario, "constraints": m, "switch_on": pol.switch.on,
            "avoidance_radius": cfg.avoidance_radius, "bodies": rows}


#: item 5's runs: (key in the JSON, scenario, overrides)
RISE_CASES = (("formation_obstacles", "formation_obstacles", {}), ("crowd", "crowd", {}),
              ("crowd n_nearby=6", "crowd", {"n_nearby": 6}))


def potential_rises(seeds):
    out = {}
    for key, sc, overrides in RISE_CASES:
        rises = []
        for cfg, s in episodes(sc, "avoidance", seeds, **overrides):
            dV = np.diff(s.potential)
            k = int(np.argmax(dV))
            if dV[k] <= 1e-9 * s.potential[0]:
                continue
            row = summarize(s, cfg)
            bc = s.body_clearance[k:k + 2].min()
            oc = s.obstacle_clearance[k:k + 2].min()
            rises.append({"seed": s.seed, "t": k * s.dt, "rise": float(dV[k]),
                          "rise_over_V0": float(dV[k] / s.potential[0]),
                          "steps_rising": int((dV > 1e-9 * s.potential[0]).sum()),
                          "clearance_then": float(min(bc, oc)),
                          "nearest": "obstacle" if oc < bc else "body",
                          "success": row["success"]})
        out[key] = {"episodes_rising": len(rises), "episodes": len(seeds),
                    "n_nearby": cfg.n_nearby, "rises": rises}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python docs/results/analysis.py",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=50, help="seeds 0 .. N - 1 (default 50)")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "analysis.json"),
                    help="the JSON file to write (default: the committed docs/results/"
                         "analysis.json); refused if it exists, unless --overwrite")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    args = ap.parse_args(argv)
    try:
        if args.episodes < 1:
            raise OutputError(f"--episodes must be at least 1, not {args.episodes}")
        check_out_file(args.out, args.overwrite)
    except OutputError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    seeds = range(args.episodes)
    try:
        res = {"seeds": f"0..{args.episodes - 1}", "twisted": twisted(seeds),
               "balance_spin": balance_spin(seeds), "unicycle_spin": unicycle_spin(seeds),
               "nearby_cap": {"note": NEARBY_NOTE,
                              **{f"n_nearby={k}": nearby_cap(seeds, k) for k in NEARBY_CAPS}},
               "potential_rises": potential_rises(seeds)}
    except KeyboardInterrupt:
        print(f"interrupted: nothing written, {args.out} is as it was", file=sys.stderr)
        return 130
    text = strict_json(res, indent=1)
    write_atomic(args.out, text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main))
