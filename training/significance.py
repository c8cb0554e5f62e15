"""How sure the comparison's differences are: paired tests on the seeds a comparison ran.

Run from the repository root, on a folder ``python -m training.compare --out DIR`` wrote
(default: the committed 50-seed comparison behind docs/RESULTS.md)::

    python -m training.significance [DIR] [--out FILE] [--overwrite]

Every entry of a comparison starts from the same seeds, so each learned entry is paired with each
scripted one seed by seed (no episodes are run; numpy and scipy only):

- success: each side's rate with its 95 % Wilson interval, the seeds only one side solves, and the
  exact McNemar test on them (two-sided binomial test of those discordant seeds at 1/2), the
  paired test for two success rates measured on the same starts;
- time to sync, on the seeds both solve: the median of the paired differences (learned minus
  scripted, s) and the two-sided Wilcoxon signed-rank test of them (zero differences dropped;
  the normal approximation with scipy's tie correction, named so that the figures do not move
  with scipy's choice of method: times are whole steps, so ties are the rule; rough below ~10
  pairs).

Prints a markdown table a policy; with ``--out``, writes it too (refused if it exists, unless
``--overwrite``). The p-values are per row, not corrected for the rows of a table.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np
from scipy import stats

#: the committed comparison behind docs/RESULTS.md (python -m training.compare --episodes 50)
DEFAULT_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs",
                           "results", "learned", "compare")
#: confidence of the success rates' intervals
LEVEL = 0.95
HEADER = ("| learned | scripted | success, learned [95 % CI] | success, scripted [95 % CI] | "
          "only learned / only scripted solves | McNemar p | time to sync: seeds both solve, "
          "median paired difference (s), Wilcoxon p |\n|---|---|---|---|---|---|---|")


def wilson(k: int, n: int) -> tuple:
    """The 95 % Wilson score interval of ``k`` successes in ``n`` (scipy's)."""
    ci = stats.binomtest(k, n).proportion_ci(LEVEL, method="wilson")
    return float(ci.low), float(ci.high)


def mcnemar_exact(only_a: int, only_b: int) -> float:
    """Two-sided exact McNemar p of ``only_a`` against ``only_b`` discordant pairs (1 if none)."""
    m = only_a + only_b
    return 1.0 if m == 0 else float(stats.binomtest(only_a, m, 0.5).pvalue)


def paired(learned: dict, scripted: dict) -> dict:
    """The paired figures of one learned and one scripted entry of a comparison's results."""
    a = {e["seed"]: e for e in learned["episodes"]}
    b = {e["seed"]: e for e in scripted["episodes"]}
    if a.keys() != b.keys():
        raise ValueError(f"{learned['policy']!r} and {scripted['policy']!r} ran different seeds; "
                         "only entries of one comparison pair up")
    if not a:
        raise ValueError(f"{learned['policy']!r} ran no episodes: nothing to pair")
    seeds = sorted(a)
    sa = np.array([bool(a[s]["success"]) for s in seeds])
    sb = np.array([bool(b[s]["success"]) for s in seeds])
    both = [s for s, x, y in zip(seeds, sa, sb) if x and y and a[s]["time_to_sync"] is not None
            and b[s]["time_to_sync"] is not None]
    d = np.array([a[s]["time_to_sync"] - b[s]["time_to_sync"] for s in both], dtype=float)
    nonzero = d[np.abs(d) > 1e-9]  # times are whole steps: a rounding residue is no difference
    n = len(seeds)
    return {"learned": learned["policy"], "scripted": scripted["policy"], "seeds": n,
            "learned_successes": int(sa.sum()), "scripted_successes": int(sb.sum()),
            "learned_ci": wilson(int(sa.sum()), n), "scripted_ci": wilson(int(sb.sum()), n),
            "only_learned": int((sa & ~sb).sum()), "only_scripted": int((sb & ~sa).sum()),
            "mcnemar_p": mcnemar_exact(int((sa & ~sb).sum()), int((sb & ~sa).sum())),
            "both_solve": len(both),
            "time_difference_median": float(np.median(d)) if len(d) else None,
            "wilcoxon_p": float(stats.wilcoxon(nonzero, method="approx").pvalue) if len(nonzero)
            else None}


def _p(x) -> str:
    return "-" if x is None else (f"{x:.2g}" if x >= 1e-4 else "< 1e-4")


def row(r: dict) -> str:
    n = r["seeds"]
    lo_a, hi_a = r["learned_ci"]
    lo_b, hi_b = r["scripted_ci"]
    dt = "-" if r["time_difference_median"] is None else f"{r['time_difference_median']:+.3g}"
    return (f"| {r['learned']} | {r['scripted']} | {r['learned_successes']}/{n} "
            f"[{100 * lo_a:.0f}, {100 * hi_a:.0f}] % | {r['scripted_successes']}/{n} "
            f"[{100 * lo_b:.0f}, {100 * hi_b:.0f}] % | {r['only_learned']} / "
            f"{r['only_scripted']} | {_p(r['mcnemar_p'])} | {r['both_solve']}, {dt}, "
            f"{_p(r['wilcoxon_p'])} |")


def tables(folder: str) -> str:
    """The markdown of every policy's ``results.json`` in ``folder`` (a compare ``--out``)."""
    names = sorted(x for x in os.listdir(folder)
                   if os.path.isfile(os.path.join(folder, x, "results.json")))
    if not names:
        raise ValueError(f"{folder!r} holds no <policy>/results.json: give a folder "
                         "python -m training.compare --out wrote")
    out = []
    for name in names:
        path = os.path.join(folder, name, "results.json")
        try:
            with open(path) as f:
                results = json.load(f)["results"]
            learned = [r for r in results if r["policy"].startswith("learned")]
            scripted = [r for r in results if not r["policy"].startswith("learned")]
            n = len(results[0]["episodes"]) if results else 0
            rows = [row(paired(a, b)) for a in learned for b in scripted]
        except (ValueError, KeyError, TypeError, IndexError) as err:  # JSONDecodeError included
            raise ValueError(f"{path}: not a comparison's results ({type(err).__name__}: "
                             f"{err})") from None
        out.append(f"### {name} ({n} seeds)\n\n{HEADER}\n" + "\n".join(rows) + "\n")
    return "\n".join(out)


def main(argv=None) -> int:
    from baselines.output import check_out_file, write_atomic

    p = argparse.ArgumentParser(prog="python -m training.significance",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("folder", nargs="?", default=DEFAULT_DIR,
                   help="a folder python -m training.compare --out wrote (default: the "
                        "committed docs/results/learned/compare)")
    p.add_argument("--out", default=None, help="also write the tables to this file")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    args = p.parse_args(argv)
    try:
        if not os.path.isdir(args.folder):
            raise ValueError(f"{args.folder!r} is not an existing folder; give one that "
                             "python -m training.compare --out wrote")
        # read first: check_out_file creates --out's folders, which a bad input would leave
        text = tables(args.folder)
        if args.out is not None:
            check_out_file(args.out, args.overwrite)
    except (OSError, ValueError) as err:  # OutputError is a ValueError
        msg = f"{type(err).__name__}: {err}" if isinstance(err, OSError) else err
        print(f"error: {msg}", file=sys.stderr)
        return 2
    print(text)
    if args.out is not None:
        write_atomic(args.out, text)
    return 0


if __name__ == "__main__":
    from baselines.cli import run_main

    sys.exit(run_main(main))
