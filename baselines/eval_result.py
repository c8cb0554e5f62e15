"""What :func:`baselines.evaluate.evaluate` returns: :class:`EvalResult`, the rows, summary and
series of one scenario x policy run, with its JSON, CSV and markdown forms, its plots and GIF,
and how it saves itself into ``--out`` (plots kept on a resume only when :data:`PLOT_CODE`, the
code that would draw them, is unchanged).
"""
from __future__ import annotations

import csv
import io
import os
from dataclasses import dataclass, field

import numpy as np

from .episode_log import RUN_LAYOUT, open_run_dir, run_identity
from .episode_metrics import ROW_FIELDS, padded
from .output import releases_out_locks
from .report import seed_text, strict_json, summary_lines, write_text


@dataclass
class EvalResult:
    """Per-episode ``rows`` (dicts with :data:`ROW_FIELDS`), their ``summary``
    (:func:`baselines.episode_metrics.aggregate`), and, when recorded, each episode's ``series``
    (:class:`baselines.episode_metrics.EpisodeSeries`; the first keeps its poses)."""

    scenario: str
    policy: str
    seeds: list
    overrides: dict
    rows: list
    summary: dict
    config: dict
    series: list = field(default_factory=list, repr=False)
    cfg: object = field(default=None, repr=False)  # the envs.config.Config that ran
    gains: dict = field(default_factory=dict)
    out: str | None = field(default=None, repr=False)  # where the episodes were written
    #: episodes this evaluation ran (the others were read back from ``out``)
    fresh: int | None = field(default=None, repr=False)
    #: what the policy was loaded from, part of the run's identity (see :func:`evaluate`)
    source: str | None = field(default=None, repr=False)

    def identity(self) -> dict:
        """What makes two runs the same run (``run.json``): a resume must match it."""
        return run_identity(self.scenario, self.policy, self.overrides, self.gains, self.source)

    def to_dict(self) -> dict:
        return {"scenario": self.scenario, "policy": self.policy, "seeds": list(self.seeds),
                "overrides": self.overrides, "gains": self.gains, "config": self.config,
                "summary": self.summary, "episodes": self.rows}

    def to_json(self, path: str | None = None) -> str:
        """The result (without series) as strict JSON (NaN and inf become null)."""
        text = strict_json(self.to_dict(), indent=2)
        if path is not None:
            write_text(path, text + "\n")
        return text

    def to_csv(self, path: str | None = None) -> str:
        """Per-episode rows as CSV (header :data:`ROW_FIELDS`; NaN written as ``nan``), the
        same text as the rows :func:`evaluate` appends one by one."""
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=list(ROW_FIELDS), lineterminator="\n")
        w.writeheader()
        for r in self.rows:
            w.writerow({k: r[k] for k in ROW_FIELDS})
        if path is not None:
            write_text(path, buf.getvalue())
        return buf.getvalue()

    def table(self) -> str:
        """The summary as aligned text."""
        s = self.summary
        lines = [(f"{self.scenario} / {self.policy}: {s['episodes']} episodes, seeds "
                 f"{seed_text(self.seeds)}")]
        for label, text in summary_lines(s, self.config):
            lines.append(f"  {label:<34} {text}")
        return "\n".join(lines)

    def series_arrays(self, hold: bool = False) -> dict:
        """Time series of all recorded episodes as (E, T_max + 1) arrays; after an episode's
        end NaN, or with ``hold`` its last value (see :func:`baselines.episode_metrics.padded`)."""
        if not self.series:
            raise ValueError("series_arrays: the result was computed with record=False")
        body = bool(self.config["collisions"])
        T = max(s.steps for s in self.series)
        return {"t": np.arange(T + 1) * self.config["dt"],
                "e_p": padded([s.e_p for s in self.series], hold),
                "e_R": padded([s.e_R for s in self.series], hold),
                "clearance": padded([s.clearance(body) for s in self.series], hold),
                "potential": padded([s.potential for s in self.series], hold),
                "steps": np.array([s.steps for s in self.series]),
                "seeds": np.array([s.seed for s in self.series])}

    def plot_paths(self, out: str) -> list:
        """The paths :meth:`plot` writes into ``out`` (a time plot for every series with a finite
        value, the trajectory when the first episode kept its poses), nothing drawn."""
        from . import plots

        arr = self.series_arrays(hold=True)
        paths = [os.path.join(out, stem + ".png")
                 for key, (stem, _, _) in plots.TIME_PLOTS.items() if np.isfinite(arr[key]).any()]
        if self.series[0].positions is not None:
            paths.append(os.path.join(out, "trajectory.png"))
        return paths

    def saved_in(self, out: str, plots: bool = True, gif: bool = False) -> bool:
        """Whether ``out`` holds what :meth:`save` (``plots``, ``gif``) would write there for
        this result, as its last whole save left it (:func:`baselines.output.saved_holds`: its
        ``saved.json``, written last, lists each file by its bytes, and what drew them):
        ``summary.json`` this result's, and the plots (and GIF) drawn by the same code and
        libraries. What a resumed run with no episode left to run checks before drawing its
        plots again."""
        from .output import saved_holds

        drawn = bool(plots and self.series)
        return saved_holds(out, {"summary.json": self.to_json() + "\n"},
                           self.plot_paths(out) if drawn else [],
                           drawn_by=_drawn_by(drawn, gif), plots=drawn, gif=gif)

    def plot(self, out: str) -> list:
        """PNG plots into directory ``out`` (see :mod:`baselines.plots`); returns the paths."""
        from . import plots

        os.makedirs(out, exist_ok=True)
        arr = self.series_arrays(hold=True)
        early = int((arr["steps"] < self.config["max_steps"]).sum())
        title = f"{self.scenario} / {self.policy}"
        lines = {"e_p": (self.config["eps_p"], "$\\epsilon_p$"),
                 "e_R": (self.config["eps_R"], "$\\epsilon_R$"),
                 "clearance": (0.0, "collision"), "potential": (None, "")}
        written = []
        for key, (stem, ylabel, log) in plots.TIME_PLOTS.items():
            path = os.path.join(out, stem + ".png")
            hline, hlabel = lines[key]
            if plots.plot_time(arr["t"], arr[key], path, ylabel, log=log, title=title,
                               hline=hline, hlabel=hlabel, ended_early=early):
                written.append(path)
        first = self.series[0]
        if first.positions is not None:
            path = os.path.join(out, "trajectory.png")
            plots.plot_trajectory(first.positions, self.cfg, path,
                                  title=f"{title}, seed {first.seed}")
            written.append(path)
        return written

    def gif(self, path: str, **kwargs) -> int:
        """Animation of the first episode (needs its poses); see :func:`plots.write_gif`."""
        from . import plots

        first = self.series[0] if self.series else None
        if first is None or first.positions is None:
            raise ValueError("gif: no episode poses recorded (record=True, keep_poses >= 1)")
        return plots.write_gif(first.positions, first.rotations, self.cfg, path, **kwargs)

    @releases_out_locks
    def save(self, out: str, *, plots: bool = True, gif: bool = False,
             overwrite: bool = False) -> list:
        """``run.json``, ``summary.json``, ``episodes.csv``, ``series.npz`` (if recorded), plots
        and an optional ``episode.gif`` into ``out`` (an earlier save's plots or GIF that this one
        does not draw are removed); returns the paths written. ``out`` must be
        empty, hold this very run (``run.json``, as :func:`evaluate` with ``out`` leaves it), or,
        with ``overwrite``, another run of this tool and nothing else (which is deleted); else
        :class:`baselines.output.OutputError`."""
        from .output import start_save, write_saved

        open_run_dir(out, self.identity(), overwrite=overwrite, resume=not overwrite)
        start_save(out)
        written = [os.path.join(out, "summary.json"), os.path.join(out, "episodes.csv")]
        self.to_json(written[0])
        self.to_csv(written[1])
        if self.series:
            path = os.path.join(out, "series.npz")
            np.savez_compressed(path, **self.series_arrays())
            written.append(path)
            if plots:
                written += self.plot(out)
        if gif:
            path = os.path.join(out, "episode.gif")
            self.gif(path)
            written.append(path)
        # an earlier save's drawings this one did not draw again (a resume with more episodes
        # and --no-plots, or without --gif) would show other data, or be what a straight run
        # with these arguments leaves out
        for name in (n for n in RUN_LAYOUT if n.endswith((".png", ".gif"))):
            path = os.path.join(out, name)
            if path not in written and os.path.isfile(path):
                os.remove(path)
        # last: what a whole save wrote (saved_in); not after a failed GIF, whose rest stays
        drawn = bool(plots and self.series)
        write_saved(out, written, drawn_by=_drawn_by(drawn, gif), plots=drawn, gif=bool(gif))
        return written


#: this project's modules whose code draws a run's plots, and its GIF (:func:`_drawn_by`)
PLOT_CODE = ("baselines.eval_result", "baselines.plots", "baselines.episode_metrics")
GIF_CODE = ("baselines.plots", "envs.render")


def _drawn_by(plots: bool, gif: bool):
    """:func:`baselines.output.drawing_code` of what a save drawing ``plots`` and ``gif`` runs
    (``None`` when it draws nothing)."""
    from .output import drawing_code

    if not (plots or gif):
        return None
    return drawing_code((PLOT_CODE if plots else ()) + (GIF_CODE if gif else ()))
