"""Learned vs scripted: every shipped policy beside every applicable baseline, same seeds, same
harness, same SPEC 7 metrics. Needs numpy (and matplotlib for plots), not torch.

    python -m training.compare                       # every shipped policy, 10 seeds each
    python -m training.compare --scenario crowd --episodes 50 --out runs/compare
    python -m training.compare --policy nonholonomic_m2 --n-agents 4 8 12
    python -m training.compare --run runs/my_sync --policy sync   # a run of yours beside it

For each shipped policy (:func:`training.shipped.shipped_policies`; ``--run FOLDER`` adds a
training run of the user's, named by its folder) on its scenario and config
overrides, over seeds ``seed .. seed + episodes - 1`` (refused where they overlap a policy's
training starts, seeds ``seed .. seed + num_envs - 1`` of its ``config.yaml``: 1,000,000 ..
1,000,031 for every shipped one): the learned policy; the learned policy behind the
safety filter (:class:`baselines.safety.SafetyFilter`) where bodies can collide; every scripted
baseline that accepts the env (``baselines.POLICIES``), and the shipped baseline behind the filter
too. One table per policy (success, first time synchronized, time to sync, share of time
synchronized after first, final errors, collisions, clearance, effort), printed and, with
``--out``, written with plots that put learned and analytic on the same axes, and with
``OUT/significance.md``, the paired tests of the seeds (:mod:`training.significance`). ``--out`` is
checked before anything runs and refused when not empty, unless ``--overwrite`` (replaces an
earlier comparison there, and is refused if the directory holds anything else) or ``--resume``
(continues the same comparison, marked by ``OUT/run.json``; an entry, or a policy's tables and
overlays, with nothing left to run keep the files of their last whole save, which its
``saved.json`` lists by their bytes with the code and library versions that drew them, so a
finished comparison is left as it was and its tables printed; what is missing or changed, or was
drawn by other code, is written again, and plots a save does not draw, such as
with ``--no-plots``, are removed); each entry's episodes are written as they finish
(``OUT/<policy>/<entry>/``, :mod:`baselines.evaluate`'s layout). ``--n-agents``
also runs every entry at other numbers of bodies (``OUT/n<k>/...``; parameter sharing): each
count once, and one that every selected policy's scenario accepts (``sync`` has a fixed graph of
4 bodies, so select others with ``--policy`` or ``--scenario``); all checked before anything
runs. ``--resume`` and ``--overwrite`` need ``--out``. Ctrl-C stops with one line (exit 130),
a reader of stdout that goes away (``| head``) with none (exit 141): the episodes already written
to ``--out`` stay, and ``--resume`` continues from them.
"""
from __future__ import annotations

import argparse
import math
import os
import sys

import numpy as np

from baselines.output import releases_out_locks

from .shipped import _RUNS, shipped_meta, shipped_policies

COLUMNS = (
    ("policy", None), ("success", "success_rate"), ("collided", "collision_rate"),
    ("first synced (s)", "first_sync_time_median"), ("time to sync (s)", "time_to_sync_median"),
    ("synced after first", "sync_fraction_after_first_median"),
    ("final e_p (m)", "final_e_p_median"), ("final e_R (rad)", "final_e_R_median"),
    ("min clearance (m)", "min_clearance"), ("effort / body", "effort_per_body_mean"),
    ("effort after first sync", "effort_after_first_sync_share"),
)
_PCT = {"success_rate", "collision_rate", "sync_fraction_after_first_median",
        "effort_after_first_sync_share"}


#: the series :func:`overlay_plots` draws, one ``compare_<key>.png`` each
OVERLAY_KEYS = ("e_p", "e_R", "clearance")
#: the modules whose code draws the overlays (baselines.output.drawing_code)
OVERLAY_CODE = ("training.compare", "baselines.eval_result", "baselines.episode_metrics")

#: what ``OUT/run.json`` names as its tool
TOOL = "training.compare"
#: the files this tool writes at the top of ``--out`` (each policy's go to ``OUT/<name>/``)
TOP_FILES = ("run.json", "results.md", "significance.md")


def out_layout() -> tuple:
    """Every file this tool writes, relative to ``--out`` (what ``--overwrite`` may find)."""
    from baselines.evaluate import RUN_LAYOUT

    per_policy = ("results.md", "results.json", "compare_*.png", "saved.json", ".tmp-*") + \
        tuple("*/" + p for p in RUN_LAYOUT)
    return TOP_FILES + (".tmp-*",) + tuple("*/" + p for p in per_policy) + \
        tuple("n*/*/" + p for p in per_policy)


def check_n_agents(names: list, counts: list) -> None:
    """``ValueError`` unless each of ``counts`` (``--n-agents``) is given once, is a number of
    bodies the config allows, is one that the scenario of every shipped policy of ``names``
    accepts (a fixed graph refuses any other count), and names no folder ``n<k>`` that a policy
    of ``names`` writes too."""
    from envs.config import build_config
    from envs.scenarios import make_config

    twice = sorted({k for k in counts if counts.count(k) > 1})
    if twice:
        raise ValueError(f"--n-agents: {', '.join(map(str, twice))} given more than once")
    for k in counts:
        try:
            build_config({"n_agents": k})
        except ValueError as err:
            raise ValueError(f"--n-agents {k}: {err}") from None
        if f"n{k}" in names:  # out/n<k>/ holds the n_agents = k tables
            raise ValueError(f"--n-agents {k}: the policy or run named 'n{k}' would share its "
                             f"folder with the tables at n_agents = {k}; rename the run's folder")
    policies = shipped_policies()
    for name in names:
        scenario, overrides, _, _ = policies[name]
        own = make_config(scenario, **overrides).n_agents
        for k in counts:
            try:
                make_config(scenario, **dict(overrides, n_agents=k))
            except ValueError as err:
                raise ValueError(
                    f"--n-agents {k}: shipped policy {name!r} cannot run at n_agents = {k}: its "
                    f"scenario {scenario!r} has {own} bodies and refuses {k} ({err}); select "
                    "policies whose scenario takes it with --policy or --scenario") from None


def _span(lo: int, hi: int) -> str:
    """Seeds ``lo .. hi`` (inclusive), compactly: ``"7"`` or ``"7..9"``."""
    return str(lo) if lo == hi else f"{lo}..{hi}"


def check_unseen_seeds(names: list, seeds: range) -> None:
    """``ValueError`` if ``seeds`` overlap the training starts of a shipped policy of ``names``:
    its run (``config.yaml``: ``seed`` T, ``num_envs`` E) started env ``e`` from
    ``reset(seed=T + e)``, so evaluation seeds ``T .. T + E - 1`` replay training episodes. The
    policy file's own record of ``seed`` (and ``num_envs``, in files exported since it was
    kept) must agree with ``config.yaml``: a folder whose ``policy.npz`` came from another run
    is refused, and so is a ``config.yaml`` edited after its run wrote it."""
    from .config import load_run_config

    policies = shipped_policies()
    for name in names:
        folder = policies[name][2]
        path = os.path.join(folder, "config.yaml")
        what = f"policy {name!r} (--run {folder!r})" if name in _RUNS else \
            f"shipped policy {name!r}"
        try:
            cfg = load_run_config(path)
        except (KeyError, ValueError) as err:
            raise ValueError(f"{what}: {_message(err)}") from None
        first, count = cfg["seed"], cfg["num_envs"]
        meta = shipped_meta(name)
        for key in ("seed", "num_envs"):
            if key in meta and meta[key] != cfg[key]:
                raise ValueError(
                    f"{what}: its policy.npz was trained with {key} {meta[key]!r}, but the "
                    f"config.yaml beside it says {cfg[key]!r}: the two come from different "
                    "runs; put the run's own config.yaml beside it")
        lo, hi = max(seeds.start, first), min(seeds.stop, first + count) - 1
        if lo <= hi:
            raise ValueError(
                f"--seed {seeds.start} --episodes {len(seeds)}: seeds "
                f"{_span(seeds.start, seeds.stop - 1)} overlap the training seeds of "
                f"{what}, {_span(first, first + count - 1)} (seed {first}, num_envs "
                f"{count}), at {_span(lo, hi)}; evaluate on seeds below {first} or from "
                f"{first + count} on")


def _message(err: Exception) -> str:
    """``err``'s text as one line for ``error: ...`` (a ``KeyError``'s without its quotes)."""
    return str(err.args[0]) if isinstance(err, KeyError) and err.args else str(err)


def entries(name: str) -> list:
    """``[(label, factory env -> policy), ...]`` compared for shipped policy ``name``."""
    import baselines
    from baselines.safety import SafetyFilter

    from .policy import load_policy

    scenario, overrides, path, baseline = shipped_policies()[name]
    out = [(f"learned ({name})", lambda env: load_policy(path, env, name=f"learned ({name})"))]
    out.append((f"learned ({name}) + filter",
                lambda env: SafetyFilter(env, load_policy(path, env, name=f"learned ({name})"))))
    for b in baselines.POLICIES:
        out.append((b, b))
    if baseline:
        out.append((f"{baseline} + filter",
                    lambda env: SafetyFilter(env, baselines.make(baseline, env))))
    return out


def needs_filter(cfg) -> bool:
    """The filter changes nothing where nothing can collide (rendezvous without obstacles)."""
    return bool(cfg.collisions or len(cfg.obstacles))


def compare_one(name: str, seeds, *, extra: dict | None = None, out: str | None = None,
                resume: bool = False, overwrite: bool = False, progress: bool = True,
                plots: bool = True) -> list:
    """Evaluate every entry of shipped policy ``name`` on ``seeds``; returns the list of
    ``EvalResult`` / ``NotApplicable`` (``extra``: more config overrides, e.g. ``n_agents``).
    With ``out`` (checked by the caller), each entry's episodes go to ``out/<name>/<entry>/`` as
    they finish (``resume`` reads back those already there; ``overwrite`` replaces an earlier
    run there, as :func:`baselines.evaluate.evaluate` does), then the table and plots."""
    from baselines.evaluate import PolicyNotApplicable, evaluate
    from baselines.output import file_sha256, safe_component
    from baselines.report import NotApplicable
    from envs.scenarios import make_config

    scenario, overrides, folder, _ = shipped_policies()[name]
    overrides = dict(overrides, **(extra or {}))
    cfg = make_config(scenario, **overrides)
    # the learned entries' runs are of this very file: a resume after retraining is refused
    source = "policy.npz sha256 " + file_sha256(os.path.join(folder, "policy.npz"))
    results = []
    for label, factory in entries(name):
        if "+ filter" in label and not needs_filter(cfg):
            continue
        sub = None if out is None else os.path.join(out, safe_component(name),
                                                      safe_component(label))
        try:
            res = evaluate(scenario, factory, seeds, overrides=overrides,
                           record=plots or out is not None, progress=progress, label=label,
                           out=sub, resume=resume, overwrite=overwrite,
                           source=source if label.startswith("learned") else None)
        except PolicyNotApplicable as err:
            results.append(NotApplicable(scenario, label, str(err)))
            continue
        # a resumed entry with no episode left to run keeps the files of its last whole save
        if sub is not None and not (resume and res.fresh == 0 and res.saved_in(sub, plots)):
            res.save(sub, plots=plots)
        results.append(res)
    if out is not None:
        write_comparison(name, results, out, plots=plots, keep=resume)
    return results


def fmt(key, x) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    if key in _PCT:
        return f"{100 * x:.0f} %"
    return f"{x:.3g}"


def table(name: str, results: list, extra: dict | None = None) -> str:
    """One markdown table of ``results`` (``NotApplicable`` rows listed below it)."""
    from baselines.report import NotApplicable

    meta = shipped_meta(name)
    ok = [r for r in results if not isinstance(r, NotApplicable)]
    head = (f"### {name}: `{meta['scenario']}` with "
            f"{', '.join(f'{k}={v}' for k, v in {**meta['overrides'], **(extra or {})}.items())}"
            f"; {ok[0].summary['episodes'] if ok else 0} seeds "
            f"({ok[0].seeds[0] if ok else 0}..{ok[0].seeds[-1] if ok else 0})")
    lines = [head, "", "| " + " | ".join(c for c, _ in COLUMNS) + " |",
             "|" + "---|" * len(COLUMNS)]
    for r in ok:
        s = r.summary
        lines.append("| " + " | ".join([r.policy] + [fmt(k, s[k]) for _, k in COLUMNS[1:]])
                     + " |")
    if meta.get("safety_filter"):
        lines += ["", f"`learned ({name})` trained through the safety filter: "
                      f"`learned ({name}) + filter` is the policy as trained; the row without "
                      "the filter shows how much it leans on it."]
    skipped = [r for r in results if isinstance(r, NotApplicable)]
    if skipped:
        lines += ["", "Not applicable: " + "; ".join(f"{r.policy} ({r.reason.split(';')[0]})"
                                                    for r in skipped)]
    return "\n".join(lines) + "\n"


def write_comparison(name: str, results: list, out: str, plots: bool = True,
                     keep: bool = False) -> list:
    """``out/<name>/results.md``, ``results.json`` and overlay plots, then ``saved.json``
    (:func:`baselines.output.write_saved`); returns the paths. ``keep`` (a resume): when the
    last whole write there wrote these very tables and drew what this one would, its files are
    kept (:func:`baselines.output.saved_holds`)."""
    from baselines.output import (
        drawing_code,
        safe_component,
        saved_holds,
        start_save,
        write_atomic,
        write_saved,
    )
    from baselines.report import NotApplicable, strict_json

    folder = os.path.join(out, safe_component(name))
    os.makedirs(folder, exist_ok=True)
    ok = [r for r in results if not isinstance(r, NotApplicable)]
    texts = {"results.md": table(name, results),
             "results.json": strict_json({"policy": name, "results": [r.to_dict() for r in ok]},
                                         indent=1)}
    drawn = bool(plots and ok and ok[0].series)
    drawn_by = drawing_code(OVERLAY_CODE) if drawn else None
    written = [os.path.join(folder, f) for f in texts]
    if keep and saved_holds(folder, texts, drawn_by=drawn_by, plots=drawn):
        return written
    start_save(folder)
    for path, text in zip(written, texts.values()):
        write_atomic(path, text)
    if drawn:
        # the learned entries and the shipped baseline; every entry stays in the table
        baseline = shipped_policies()[name][3]
        shown = [r for r in ok if r.policy.startswith("learned") or r.policy == baseline]
        written += overlay_plots(shown, folder, title=name)
    for key in OVERLAY_KEYS:  # an earlier write's overlays not drawn again (as evaluate's save)
        path = os.path.join(folder, f"compare_{key}.png")
        if path not in written and os.path.isfile(path):
            os.remove(path)
    write_saved(folder, written, drawn_by=drawn_by, plots=drawn)
    return written


def overlay_plots(results: list, folder: str, title: str) -> list:
    """Median (line) and 25-75 % band of e_p, e_R and clearance over time, one colour per
    policy of ``results``, on shared axes; each written to a temporary file, then renamed (an
    interrupted run leaves no partial PNG)."""
    from matplotlib.figure import Figure

    from baselines.episode_metrics import band

    cfg = results[0].config
    axes = {"e_p": ("position spread $e_p$ (m)", True, cfg["eps_p"]),
            "e_R": ("attitude spread $e_R$ (rad)", True, cfg["eps_R"]),
            "clearance": ("smallest clearance $\\min d - r$ (m)", False, 0.0)}
    keys = [(key, *axes[key]) for key in OVERLAY_KEYS]
    written = []
    for key, ylabel, log, hline in keys:
        path = os.path.join(folder, f"compare_{key}.png")
        fig = Figure(figsize=(7.0, 4.2), layout="constrained")
        ax = fig.add_subplot()
        drawn = False
        for r in results:
            arr = r.series_arrays(hold=True)
            vals = arr[key]
            if not np.isfinite(vals).any():
                continue
            med, lo, hi = band(vals)
            if log:
                floor = 1e-6
                med, lo, hi = (np.maximum(x, floor) for x in (med, lo, hi))
            line, = ax.plot(arr["t"], med, linewidth=1.4, label=r.policy)
            ax.fill_between(arr["t"], lo, hi, alpha=0.15, linewidth=0, color=line.get_color())
            drawn = True
        if not drawn:
            continue
        ax.axhline(hline, color="k", linestyle="--", linewidth=0.8)
        if log:
            ax.set_yscale("log")
        ax.set_xlabel("time (s)")
        ax.set_ylabel(ylabel)
        ax.set_title(f"{title}: median and 25-75 % over {results[0].summary['episodes']} seeds",
                     fontsize=10)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
        tmp = os.path.join(folder, f".tmp-compare_{key}.png")
        fig.savefig(tmp, dpi=100)
        os.replace(tmp, path)
        written.append(path)
    return written


# ---------------------------------------------------------------------- CLI
def build_parser() -> argparse.ArgumentParser:
    names = sorted(shipped_policies())
    scen = sorted({v[0] for v in shipped_policies().values()})
    p = argparse.ArgumentParser(prog="python -m training.compare",
                                description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", action="append", default=[],
                   help=f"only shipped policies of this scenario (repeatable): {scen}")
    p.add_argument("--policy", action="append", default=[],
                   help=f"only this shipped policy (repeatable): {names}")
    p.add_argument("--run", action="append", default=[], metavar="FOLDER",
                   help="also a training run of yours (python -m training.train --out FOLDER), "
                        "compared as a shipped policy is, under its folder's name "
                        "(repeatable); alone, only the runs")
    p.add_argument("--episodes", type=int, default=10, help="seeds per policy (default 10)")
    p.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    p.add_argument("--n-agents", type=int, nargs="+", default=None,
                   help="also run at these numbers of bodies (parameter sharing; each once, "
                        "and one every selected policy's scenario accepts)")
    p.add_argument("--out", default=None, help="write tables and plots here")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an earlier comparison in --out (refused if --out holds "
                        "anything else)")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted comparison in --out (runs only missing seeds)")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--quiet", action="store_true", help="no per-episode progress on stderr")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return run(args)
    except KeyboardInterrupt:  # as baselines.evaluate: one line, not a traceback
        if args.out is not None and os.path.isdir(args.out):
            print(f"interrupted: finished episodes are in {args.out} (continue with --resume)",
                  file=sys.stderr)
        return 130


@releases_out_locks
def run(args) -> int:
    """:func:`main` on parsed ``args``; returns the exit status."""
    from .shipped import extra_runs, run_folders

    try:
        runs = run_folders(args.run)
        for name, folder in runs.items():
            # its tables go to OUT/<name>/: not one of this tool's own top-level files
            if name.lower() in TOP_FILES:  # (a case-blind file system has one of each)
                raise ValueError(f"--run {folder!r}: the name {name!r} is taken by this tool's "
                                 f"own OUT/{name}; rename the folder")
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    with extra_runs(runs):
        return _run(args, runs)


def _run(args, runs: dict) -> int:
    try:
        shipped = shipped_policies()
    except ValueError as err:  # a damaged policy file (PolicyFileError), named
        print(f"error: {err}", file=sys.stderr)
        return 2
    if not shipped:
        print("error: no shipped policies under training/policies/", file=sys.stderr)
        return 2
    from envs import SCENARIOS

    order = list(SCENARIOS)  # the scenarios' order (sync first), then by name
    # the runs given, and the shipped policies selected (all of them unless --run alone)
    alone = runs and not args.policy and not args.scenario
    names = sorted((n for n in shipped if n in runs or (
                        not alone and (not args.policy or n in args.policy)
                        and (not args.scenario or shipped[n][0] in args.scenario))),
                   key=lambda n: (order.index(shipped[n][0]) if shipped[n][0] in order
                                  else len(order), n))
    unknown = [n for n in args.policy if n not in shipped] + \
        [s for s in args.scenario if s not in {v[0] for v in shipped.values()}]
    if unknown or not names:
        print(f"error: nothing shipped matches {unknown or args.policy + args.scenario}; shipped "
              f"policies: {sorted(shipped)}", file=sys.stderr)
        return 2
    if args.episodes < 1 or args.seed < 0:
        print("error: --episodes must be >= 1 and --seed >= 0", file=sys.stderr)
        return 2
    if (args.resume or args.overwrite) and args.out is None:
        print("error: --resume and --overwrite need --out", file=sys.stderr)
        return 2
    from baselines.output import plots_need

    problem = plots_need(args.out is not None and not args.no_plots)
    if problem is not None:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    counts = args.n_agents or []
    seeds = range(args.seed, args.seed + args.episodes)
    try:  # every argument, then --out, before any episode runs
        check_n_agents(names, counts)
        check_unseen_seeds(names, seeds)
        if args.out is not None:
            from baselines.episode_log import open_run_dir

            open_run_dir(args.out, {"tool": TOOL, "policies": names, "n_agents": counts},
                         out_layout(), overwrite=args.overwrite, resume=args.resume)
    except (KeyError, ValueError) as err:  # OutputError is a ValueError
        print(f"error: {_message(err)}", file=sys.stderr)
        return 2
    md = []
    for name in names:
        extras = [None] + [{"n_agents": n} for n in counts]
        for extra in extras:
            at = "" if extra is None else f" at n_agents={extra['n_agents']}"
            print(f"== {name}{at}: {len(seeds)} seeds", file=sys.stderr, flush=True)
            try:
                res = compare_one(name, seeds, extra=extra, progress=not args.quiet,
                                  plots=args.out is not None and not args.no_plots,
                                  resume=args.resume, overwrite=args.overwrite,
                                  out=None if args.out is None else (
                                      args.out if extra is None else
                                      os.path.join(args.out, f"n{extra['n_agents']}")))
            except (KeyError, ValueError) as err:  # OutputError is a ValueError
                print(f"error: {_message(err)}", file=sys.stderr)
                return 2
            text = table(name, res, extra)
            print(text)
            md.append(text)
    if args.out is not None:
        from baselines.output import write_atomic

        write_atomic(os.path.join(args.out, "results.md"), "\n".join(md))
        if any(os.path.isfile(os.path.join(args.out, name, "results.json")) for name in names):
            from .significance import tables as paired_tests  # the paired tests of these seeds

            write_atomic(os.path.join(args.out, "significance.md"), paired_tests(args.out))
        print(f"wrote {args.out} (paired tests of the seeds: significance.md)")
    return 0


if __name__ == "__main__":
    from baselines.cli import run_main

    sys.exit(run_main(main))
