"""Learning curves of the shipped policies, from each one's ``curve.csv`` (numpy, matplotlib).

    python -m training.curves --out runs/curves    # curve_<name>.png per shipped policy

Each row of ``curve.csv`` is one PPO rollout: the SPEC 7 figures of the episodes that ended in
it (stochastic policy, training starts), against agent-steps and wall time. Plotted: success
rate, collision rate, and the median final ``e_p`` and ``e_R`` with their thresholds.
"""
from __future__ import annotations

import argparse
import csv
import os
import sys

import numpy as np

from .shipped import shipped_policies


def read_curve(path: str) -> dict:
    """Columns of ``curve.csv`` as float arrays (empty cells NaN), rows with episodes only."""
    with open(path, newline="", encoding="utf-8") as f:
        rows = [r for r in csv.DictReader(f) if r["episodes"] not in ("", "0")]
    return {k: np.array([float(r[k]) if r[k] != "" else np.nan for r in rows])
            for k in (rows[0].keys() if rows else ())}


def smooth(x: np.ndarray, k: int = 9) -> np.ndarray:
    """Moving median over ``k`` rollouts (each holds few episodes, so single rows are noisy)."""
    out = np.full_like(x, np.nan)
    for i in range(len(x)):
        w = x[max(0, i - k // 2): i + k // 2 + 1]
        w = w[np.isfinite(w)]
        if w.size:
            out[i] = np.median(w)
    return out


def plot_policy(name: str, folder: str, path: str, eps=(0.1, 0.05)) -> None:
    from matplotlib.figure import Figure

    c = read_curve(os.path.join(folder, "curve.csv"))
    fig = Figure(figsize=(9.0, 3.4), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    steps = c["timesteps"] / 1e6
    ax1.plot(steps, smooth(c["success_rate"]), label="success")
    ax1.plot(steps, smooth(c["collision_rate"]), label="collided")
    ax1.set_ylim(-0.03, 1.03)
    ax1.set_xlabel("agent-steps (millions)")
    ax1.set_ylabel("share of episodes")
    ax1.legend(fontsize=8)
    ax2.plot(steps, smooth(c["e_p_median"]), label="final $e_p$ (m)")
    ax2.plot(steps, smooth(c["e_R_median"]), label="final $e_R$ (rad)")
    ax2.axhline(eps[0], color="C0", linestyle="--", linewidth=0.8)
    ax2.axhline(eps[1], color="C1", linestyle="--", linewidth=0.8)
    ax2.set_yscale("log")
    ax2.set_xlabel("agent-steps (millions)")
    ax2.legend(fontsize=8)
    minutes = c["wall_s"][-1] / 60 if len(c["wall_s"]) else float("nan")
    fig.suptitle(f"{name}: training episodes (stochastic policy), moving median of 9 rollouts; "
                 f"{minutes:.0f} min wall", fontsize=10)
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
    fig.savefig(path, dpi=100)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m training.curves", description=__doc__.split(
        "\n\n")[0])
    p.add_argument("--out", required=True, help="directory for the PNGs (refused if not empty)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the curve_*.png this tool wrote there (nothing else)")
    args = p.parse_args(argv)
    from baselines.output import OutputError, prepare_out_dir

    try:
        prepare_out_dir(args.out, overwrite=args.overwrite, patterns=("curve_*.png",))
    except OutputError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    from envs.scenarios import make_config

    for name, (scenario, overrides, folder, _) in shipped_policies().items():
        cfg = make_config(scenario, **overrides)
        path = os.path.join(args.out, f"curve_{name}.png")
        plot_policy(name, folder, path, eps=(cfg.eps_p, cfg.eps_R))
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
