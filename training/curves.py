"""Learning curves of the shipped policies, from each one's ``curve.csv`` (numpy, matplotlib).

    python -m training.curves --out runs/curves    # curve_<name>.png per shipped policy
    python -m training.curves --run runs/crowd --run docs/results/learned/runs/crowd_first \
        --out runs/curves                          # curve_<folder>.png per training run

Each row of ``curve.csv`` is one PPO rollout: the SPEC 7 figures of the episodes that ended in
it (stochastic policy, training starts), against agent-steps and wall time. Plotted: success
rate, collision rate, and the median final ``e_p`` and ``e_R`` with their thresholds.

``--run`` plots the training runs named instead (folders that ``python -m training.train --out``
wrote, or the records in ``docs/results/learned/runs/``: a ``curve.csv`` and the run's
``config.yaml``, whose scenario gives the thresholds), each as ``curve_<folder name>.png``.

The tool writes exactly ``curve_<name>.png`` for each shipped policy, so ``--out`` may be a shared
folder (e.g. ``docs/img``): other files there are never touched. Before anything is drawn it
checks every ``curve.csv`` and refuses (exit 2, one line) if one of its PNGs is already there,
unless ``--overwrite``. Each PNG is written whole through a temporary file: an old one is replaced
only by a complete new one, and nothing is deleted. Ctrl-C stops with one line (exit 130).
"""
from __future__ import annotations

import argparse
import csv
import io
import os
import sys

import numpy as np

from .shipped import shipped_policies

COLUMNS = ("timesteps", "wall_s", "episodes", "success_rate", "collision_rate", "e_p_median",
           "e_R_median")


class CurveError(ValueError):
    """A ``curve.csv`` that cannot be plotted (the CLI prints it as one line, exit 2)."""


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line (the usage is in ``--help``)."""

    def error(self, message):
        self.exit(2, f"error: {message} (see --help)\n")


def read_curve(path: str) -> dict:
    """Columns of ``curve.csv`` as float arrays (empty cells NaN), rows with episodes only.

    ``CurveError`` naming ``path`` if it cannot be read, lacks one of :data:`COLUMNS`, holds a
    cell that is not a number, or has no row with episodes."""
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            fields = reader.fieldnames or []
            missing = [k for k in COLUMNS if k not in fields]
            if missing:
                raise CurveError(f"{path}: expected a curve.csv with columns "
                                 f"{', '.join(COLUMNS)}; missing {', '.join(missing)}")
            rows = [r for r in reader if (r["episodes"] or "") not in ("", "0")]
    except OSError as err:
        raise CurveError(f"{path}: cannot read the policy's curve.csv: "
                         f"{err.strerror or err}") from None
    except (UnicodeDecodeError, csv.Error) as err:
        raise CurveError(f"{path}: expected a CSV file (curve.csv): {err}") from None
    if not rows:
        raise CurveError(f"{path}: expected rows with episodes > 0; it has none")
    try:
        return {k: np.array([float(r[k]) if r[k] not in ("", None) else np.nan for r in rows])
                for k in fields if k is not None}
    except ValueError as err:
        raise CurveError(f"{path}: expected numbers in every cell: {err}") from None


def smooth(x: np.ndarray, k: int = 9) -> np.ndarray:
    """Moving median over ``k`` rollouts (each holds few episodes, so single rows are noisy)."""
    out = np.full_like(x, np.nan)
    for i in range(len(x)):
        w = x[max(0, i - k // 2): i + k // 2 + 1]
        w = w[np.isfinite(w)]
        if w.size:
            out[i] = np.median(w)
    return out


def plot_policy(name: str, c: dict, eps=(0.1, 0.05)) -> bytes:
    """The PNG (bytes) of the learning curve ``c`` (:func:`read_curve`) of policy ``name``."""
    from matplotlib.figure import Figure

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
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return buf.getvalue()


def plan(out: str) -> list:
    """``[(name, curve, eps, path)]`` for every shipped policy, all inputs read and checked
    (``CurveError``), nothing written."""
    from baselines.output import safe_component
    from envs.scenarios import make_config

    policies = shipped_policies()
    if not policies:
        raise CurveError("expected shipped policies in training/policies/; found none")
    jobs, seen = [], {}
    for name, (scenario, overrides, folder, _) in policies.items():
        curve = read_curve(os.path.join(folder, "curve.csv"))
        try:
            cfg = make_config(scenario, **overrides)
        except (KeyError, TypeError, ValueError) as err:
            raise CurveError(f"{os.path.join(folder, 'policy.npz')}: expected a known scenario "
                             f"and config overrides: {err}") from None
        file = f"curve_{safe_component(name)}.png"
        if file in seen:
            raise CurveError(f"shipped policies {seen[file]!r} and {name!r} would both write "
                             f"{file}")
        seen[file] = name
        jobs.append((name, curve, (cfg.eps_p, cfg.eps_R), os.path.join(out, file)))
    return jobs


def plan_runs(out: str, runs: list) -> list:
    """:func:`plan` for the training-run folders ``runs`` (each holding ``curve.csv`` and the
    run's ``config.yaml``), named after their folders."""
    from baselines.output import safe_component
    from envs.scenarios import make_config

    from .config import load_config

    jobs, seen = [], {}
    for run in runs:
        folder = os.path.normpath(run)
        if not os.path.isdir(folder):
            raise CurveError(f"--run {run!r}: expected a training run's folder (curve.csv, "
                             "config.yaml)")
        path = os.path.join(folder, "config.yaml")
        if not os.path.isfile(path):
            raise CurveError(f"{path}: expected the run's config.yaml beside its curve.csv")
        curve = read_curve(os.path.join(folder, "curve.csv"))
        try:
            cfg = load_config(path)
            env_cfg = make_config(cfg["scenario"], **cfg["overrides"])
        except (KeyError, TypeError, ValueError) as err:
            raise CurveError(f"{path}: expected a training config of a known scenario: "
                             f"{err}") from None
        name = safe_component(os.path.basename(os.path.abspath(folder)))
        file = f"curve_{name}.png"
        if file in seen:
            raise CurveError(f"--run {seen[file]!r} and --run {run!r} would both write {file}")
        seen[file] = run
        jobs.append((name, curve, (env_cfg.eps_p, env_cfg.eps_R), os.path.join(out, file)))
    return jobs


def check_targets(out: str, paths: list, overwrite: bool) -> None:
    """``OutputError`` if a path of ``paths`` is there and ``overwrite`` is not given, or is there
    and not a regular file (which ``--overwrite`` does not replace)."""
    from baselines.output import OutputError

    held = [p for p in paths if os.path.lexists(p)]
    odd = [os.path.basename(p) for p in held if os.path.islink(p) or not os.path.isfile(p)]
    if odd:
        raise OutputError(f"--out {out!r}: {', '.join(odd)} is there and is not a regular file; "
                          "move it away or choose another directory")
    if held and not overwrite:
        names = ", ".join(os.path.basename(p) for p in held)
        raise OutputError(f"--out {out!r} already holds {names} (this tool's output); give "
                          "--overwrite to replace them (nothing else there is touched), or "
                          "choose another directory")


def main(argv=None) -> int:
    p = _Parser(prog="python -m training.curves", description=__doc__.split("\n\n")[0],
                epilog="Exit status: 0 done, 1 a PNG could not be written, 2 bad input or "
                       "output directory (one line on stderr), 130 interrupted, 141 the reader "
                       "of stdout went away (| head).")
    p.add_argument("--out", required=True,
                   help="directory for curve_<name>.png (created if missing; may hold other "
                        "files, which stay as they are)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the curve_<name>.png already there (nothing else is touched)")
    p.add_argument("--run", action="append", metavar="DIR",
                   help="a training run's folder (curve.csv and config.yaml) to plot instead "
                        "of the shipped policies; repeat for several")
    args = p.parse_args(argv)
    from baselines.output import OutputError, prepare_out_dir, write_atomic

    done, jobs = 0, []
    try:
        try:
            jobs = plan_runs(args.out, args.run) if args.run else plan(args.out)
            if os.path.exists(args.out) and not os.path.isdir(args.out):
                raise OutputError(f"--out {args.out!r} is a file; expected a directory")
            check_targets(args.out, [j[3] for j in jobs], args.overwrite)
            prepare_out_dir(args.out, resume=True, lock=False)  # created, writable; kept as is
        except (CurveError, OutputError) as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        for name, curve, eps, path in jobs:
            data = plot_policy(name, curve, eps=eps)
            try:
                write_atomic(path, data)
            except OSError as err:
                print(f"error: cannot write {path}: {err.strerror or err} ({done} of "
                      f"{len(jobs)} PNGs written)", file=sys.stderr)
                return 1
            done += 1
            print(f"wrote {path}", flush=True)
    except KeyboardInterrupt:
        said = (f"{done} of {len(jobs)} PNGs written in {args.out}, the others are as they "
                "were" if jobs else "nothing written")
        print(f"interrupted: {said}", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    from baselines.cli import run_main

    sys.exit(run_main(main))
