"""How evaluation results are written down: the markdown table, the summary lines, JSON-safe
values and files. No simulation here; :mod:`baselines.evaluate` produces what this formats."""
from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np


@dataclass
class NotApplicable:
    scenario: str
    policy: str
    reason: str


_MD_HEADER = ("scenario", "policy", "episodes", "success", "synced", ("time to sync (s) "
              "median [IQR]"), "collision rate", "min clearance", "final e_p median",
              "final e_R median", "effort / body")


def markdown_table(results: list, overrides: dict | None = None) -> str:
    """A markdown table of :class:`EvalResult` rows, then the pairs that do not apply."""
    lines = ["| " + " | ".join(_MD_HEADER) + " |", "|" + "---|" * len(_MD_HEADER)]
    skipped = []
    for r in results:
        if isinstance(r, NotApplicable):
            skipped.append(r)
            continue
        s = r.summary
        cells = [r.scenario, r.policy, str(s["episodes"]), _pct(s["success_rate"]),
                 _pct(s["sync_rate"]), _tts(s), _pct(s["collision_rate"]),
                 _num(s["min_clearance"]), _num(s["final_e_p_median"]),
                 _num(s["final_e_R_median"]), _num(s["effort_per_body_mean"])]
        lines.append("| " + " | ".join(cells) + " |")
    if overrides:
        lines += ["", "Config overrides: " + ", ".join(f"`{k}={v}`" for k, v in
                                                       overrides.items())]
    if skipped:
        lines += ["", "Not applicable (the policy refuses the scenario):", ""]
        lines += [f"- {r.scenario} / {r.policy}: {r.reason}" for r in skipped]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------- formatting
def _num(x, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.{digits}g}"


def _pct(x) -> str:
    return f"{100.0 * x:.0f} %"


def _pct_or_dash(x) -> str:
    return "-" if x is None or not math.isfinite(x) else _pct(x)


def _tts(s) -> str:
    if not math.isfinite(s["time_to_sync_median"]):
        return "-"
    return (f"{_num(s['time_to_sync_median'])} [{_num(s['time_to_sync_q25'])}, "
            f"{_num(s['time_to_sync_q75'])}]")


def summary_lines(s: dict, config: dict) -> list:
    E = s["episodes"]
    synced = round(s["sync_rate"] * E)
    return [
        ("success rate", f"{_pct(s['success_rate'])} ({round(s['success_rate'] * E)}/{E})"),
        ("synchronized at the end", f"{_pct(s['sync_rate'])} ({synced}/{E})"),
        ("time to sync (s)", (f"median {_num(s['time_to_sync_median'])}, IQR "
                             f"[{_num(s['time_to_sync_q25'])}, {_num(s['time_to_sync_q75'])}]"
                             f" over {synced} synced; horizon {_num(config['horizon'])}")),
        ("first synchronized (s)", (
            f"median {_num(s['first_sync_time_median'])}, IQR "
            f"[{_num(s['first_sync_time_q25'])}, {_num(s['first_sync_time_q75'])}]; "
            f"synchronized after it: median {_pct_or_dash(s['sync_fraction_after_first_median'])}"
            " of the time")),
        ("final e_p", (f"median {_num(s['final_e_p_median'])}, IQR "
                      f"[{_num(s['final_e_p_q25'])}, {_num(s['final_e_p_q75'])}]"
                      f" (eps_p {_num(config['eps_p'])})")),
        ("final e_R (rad)", (f"median {_num(s['final_e_R_median'])}, IQR "
                            f"[{_num(s['final_e_R_q25'])}, {_num(s['final_e_R_q75'])}]"
                            f" (eps_R {_num(config['eps_R'])})")),
        ("collision rate", (f"{_pct(s['collision_rate'])} (body-body "
                           f"{_pct(s['body_collision_rate'])}, obstacle "
                           f"{_pct(s['obstacle_collision_rate'])}; {s['collisions_total']} "
                           f"colliding pairs)")),
        ("min clearance", (f"{_num(s['min_clearance'])} (median over episodes "
                          f"{_num(s['min_clearance_median'])})")),
        ("effort per body", f"mean {_num(s['effort_per_body_mean'])}"),
        ("constraint violation", f"max {_num(s['constraint_violation_max'])}"),
        ("max V_c increase / step", _num(s["max_potential_increase"])),
    ]


def seed_text(seeds) -> str:
    if len(seeds) > 1 and seeds == list(range(seeds[0], seeds[0] + len(seeds))):
        return f"{seeds[0]}..{seeds[-1]}"
    return ", ".join(map(str, seeds))


def progress_line(label, k, E, row, secs) -> str:
    state = "success" if row["success"] else ("collision" if row["collided"] else "not synced")
    tts = row["time_to_sync"]
    tts = f"{tts:.2f} s" if math.isfinite(tts) else "-"
    return (f"[{label}] episode {k + 1}/{E} seed {row['seed']}: {state}, time to sync {tts}, "
            f"e_p {row['final_e_p']:.3g}, e_R {row['final_e_R']:.3g}, {row['steps']} steps, "
            f"{secs:.1f} s")


def plain(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    if hasattr(v, "weights"):  # a Graph
        return v.weights.tolist()
    return v


def jsonable(x):
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    x = plain(x)
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, (list, tuple)):
        return jsonable(x)
    return x


def write_text(path: str, text: str) -> None:
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w", encoding="utf-8") as f:
        f.write(text)
