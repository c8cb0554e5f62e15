"""How evaluation results are written down: the markdown table, the summary lines, JSON-safe
values and files. No simulation here; :mod:`baselines.evaluate` produces what this formats."""
from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from envs.core.graph import plain_weights

from .output import write_atomic


@dataclass
class NotApplicable:
    scenario: str
    policy: str
    reason: str


_MD_HEADER = ("scenario", "policy", "episodes", "success", "synced", ("time to sync (s) "
              "median [IQR]"), "collision rate", "min clearance (m)", "final e_p (m) median",
              "final e_R (rad) median", "effort / body (m^2/s + rad^2/s)")
#: what the words of the table mean (SPEC 7), printed under it
MEANINGS = ("success: synchronized at the end of the episode (e_p < eps_p and e_R < eps_R) with "
            "no collision; e_p = max_ij |z_i - z_j| is the position spread, e_R the largest "
            "attitude difference; clearance = min distance - r to what can be hit; effort = "
            "sum over steps of (|v|^2 + |w|^2) dt")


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
    lines += ["", MEANINGS + "."]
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
    """``(label, text)`` pairs of the printed summary; labels carry units and meanings."""
    E = s["episodes"]
    synced = round(s["sync_rate"] * E)
    return [
        ("success rate", (f"{_pct(s['success_rate'])} ({round(s['success_rate'] * E)}/{E}): "
                          "synchronized at the end, no collision")),
        ("synchronized at the end", (f"{_pct(s['sync_rate'])} ({synced}/{E}): e_p < eps_p and "
                                     "e_R < eps_R at the last step")),
        ("time to sync (s)", (f"median {_num(s['time_to_sync_median'])}, IQR "
                             f"[{_num(s['time_to_sync_q25'])}, {_num(s['time_to_sync_q75'])}]"
                             f" over {synced} synced; horizon {_num(config['horizon'])}")),
        ("first synchronized (s)", (
            f"median {_num(s['first_sync_time_median'])}, IQR "
            f"[{_num(s['first_sync_time_q25'])}, {_num(s['first_sync_time_q75'])}]; "
            f"synchronized after it: median {_pct_or_dash(s['sync_fraction_after_first_median'])}"
            " of the time")),
        ("final position spread e_p (m)", (
            f"median {_num(s['final_e_p_median'])}, IQR [{_num(s['final_e_p_q25'])}, "
            f"{_num(s['final_e_p_q75'])}] (eps_p {_num(config['eps_p'])})")),
        ("final attitude spread e_R (rad)", (
            f"median {_num(s['final_e_R_median'])}, IQR [{_num(s['final_e_R_q25'])}, "
            f"{_num(s['final_e_R_q75'])}] (eps_R {_num(config['eps_R'])})")),
        ("collision rate", (f"{_pct(s['collision_rate'])} (body-body "
                           f"{_pct(s['body_collision_rate'])}, obstacle "
                           f"{_pct(s['obstacle_collision_rate'])}; {s['collisions_total']} "
                           f"colliding pairs)")),
        ("min clearance (m)", (f"{_num(s['min_clearance'])} (distance - r to what can be hit; "
                              f"median over episodes {_num(s['min_clearance_median'])})")),
        ("effort per body (m^2/s + rad^2/s)", (f"mean {_num(s['effort_per_body_mean'])} (sum "
                                               "over steps of (|v|^2 + |w|^2) dt; "
                                               f"{_pct_or_dash(s['effort_after_first_sync_share'])}"
                                               " of it after the first sync)")),
        ("constraint violation (m/s)", (f"max {_num(s['constraint_violation_max'])} (speed "
                                        "along a forbidden axis)")),
        ("max V_c increase / step", f"{_num(s['max_potential_increase'])} (potential, SPEC 6)"),
    ]


def seed_text(seeds) -> str:
    if len(seeds) > 1 and seeds == list(range(seeds[0], seeds[0] + len(seeds))):
        return f"{seeds[0]}..{seeds[-1]}"
    return ", ".join(map(str, seeds))


def progress_line(label, k, E, row, secs) -> str:
    state = "success" if row["success"] else ("collision" if row["collided"] else "not synced")
    tts = row["time_to_sync"]
    tts = f"{tts:.2f} s" if math.isfinite(tts) else "-"
    count = f"{k + 1}" if E is None else f"{k + 1}/{E}"
    return (f"[{label}] episode {count} seed {row['seed']}: {state}, time to sync {tts}, "
            f"e_p {row['final_e_p']:.3g}, e_R {row['final_e_R']:.3g}, {row['steps']} steps, "
            f"{secs:.1f} s")


def plain(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    if hasattr(v, "to_plain"):  # a Graph
        return v.to_plain()
    if sp.issparse(v):  # a weight matrix given sparse: as a Graph writes its weights
        return plain_weights(v)
    return v


def jsonable(x):
    """``x`` in plain Python for JSON: keys as strings, numpy values and graphs as plain ones,
    NaN and inf as ``None``."""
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


def strict_json(x, **kwargs) -> str:
    """``x`` as strict JSON, which has no NaN or inf: those become ``null`` (:func:`jsonable`);
    ``kwargs`` go to :func:`json.dumps`. Every JSON file of baselines and training is written
    through it."""
    return json.dumps(jsonable(x), allow_nan=False, **kwargs)


def write_text(path: str, text: str) -> None:
    """Write ``text`` to ``path`` whole or not at all (:func:`baselines.output.write_atomic`)."""
    write_atomic(path, text)
