"""One run of :mod:`baselines.evaluate` on disk: ``run.json`` says what ran, ``episodes.csv`` and
``series/seed_<s>.npz`` grow by one episode as each finishes, so that an interrupted run keeps
what it did and a resumed one reads it back instead of running it again."""
from __future__ import annotations

import json
import os
import zipfile

from .episode_metrics import ROW_FIELDS, EpisodeSeries, row_from_strings
from .output import OutputError, append_csv_row, clear_run, prepare_out_dir, read_csv_rows
from .report import seed_text, strict_json, write_text

#: the files of one run, relative to its directory: all that ``--overwrite`` may find there
RUN_LAYOUT = ("run.json", "summary.json", "episodes.csv", "series.npz", "series/seed_*.npz",
              "series/.tmp-*", "position_error.png", "attitude_error.png", "clearance.png",
              "potential.png", "trajectory.png", "episode.gif", "saved.json", ".tmp-*")


def run_identity(scenario: str, policy: str, overrides: dict, gains: dict,
                 source: str | None = None) -> dict:
    """The JSON form of what a run is (``run.json``); two runs with equal identities and seeds
    give equal rows. ``source``: what the policy was loaded from (a learned policy's file
    digest), where its name does not say."""
    ident = {"tool": "baselines.evaluate", "scenario": scenario, "policy": policy,
             "overrides": overrides, "gains": gains}
    if source is not None:
        ident["source"] = source
    return json.loads(strict_json(ident))


def open_run_dir(path: str, identity: dict, layout: tuple = RUN_LAYOUT, *, overwrite: bool,
                 resume: bool) -> None:
    """Check ``path`` (:func:`baselines.output.prepare_out_dir`); with ``overwrite``, first
    delete the earlier run of ``identity["tool"]`` there, files ``layout``
    (:func:`baselines.output.clear_run`); refuse to resume a different run; write ``run.json``."""
    if overwrite and resume:
        raise OutputError("give overwrite (--overwrite) or resume (--resume), not both")
    if overwrite:
        clear_run(path, layout, identity["tool"])
    else:
        prepare_out_dir(path, resume=resume)
    run_file = os.path.join(path, "run.json")
    if os.path.exists(run_file):
        try:
            with open(run_file, encoding="utf-8") as f:
                held = json.load(f)
        except (OSError, UnicodeDecodeError, ValueError) as err:
            raise OutputError(f"{run_file!r} cannot be read as a run record: {err}") from None
        if not isinstance(held, dict):
            raise OutputError(f"{run_file!r} is not a run record (a JSON object), got "
                              f"{type(held).__name__}")
        for key in identity:
            if held.get(key) != identity[key]:
                raise OutputError(f"{path!r} holds another run ({key} {held.get(key)!r}, this run "
                                  f"{identity[key]!r}); choose another directory or --overwrite")
    elif os.listdir(path) and not overwrite:
        raise OutputError(f"{path!r} has no run.json: it holds no run of this tool to resume; "
                          "choose another directory or --overwrite")
    write_text(run_file, strict_json(identity, indent=2) + "\n")


class EpisodeLog:
    """One run's episodes on disk: each row appended to ``episodes.csv`` and each series saved
    to ``series/seed_<s>.npz`` as the episode finishes; with ``resume``, the episodes already
    there are read back instead of run."""

    def __init__(self, path: str, identity: dict, seeds, *, overwrite: bool, resume: bool):
        open_run_dir(path, identity, overwrite=overwrite, resume=resume)
        self.csv = os.path.join(path, "episodes.csv")
        self.series_dir = os.path.join(path, "series")
        self.done = {}
        self.added = 0  # episodes recorded by this log (not read back)
        if resume and os.path.exists(self.csv):
            for rec in read_csv_rows(self.csv, ROW_FIELDS):
                try:
                    row = row_from_strings(rec)
                except (KeyError, ValueError, TypeError) as err:  # TypeError: a missing field
                    raise OutputError(f"{self.csv!r}: unreadable row {rec} ({err})") from None
                self.done[row["seed"]] = row
            extra = sorted(s for s in self.done if s not in seeds)
            if extra:
                raise OutputError(f"{self.csv!r} holds seeds {seed_text(extra)} outside this "
                                  f"run's seeds; resume with the same --seed and at least as "
                                  f"many --episodes")

    def _series_path(self, seed: int) -> str:
        return os.path.join(self.series_dir, f"seed_{seed}.npz")

    def get(self, seed: int, record: bool):
        """``(row, series or None)`` of a finished episode, or ``None`` if it must run."""
        row = self.done.get(seed)
        if row is None or not record:
            return None if row is None else (row, None)
        path = self._series_path(seed)
        if not os.path.exists(path):
            raise OutputError(f"{path!r} is missing for the finished seed {seed} (deleted, or "
                              "the run that finished it kept no series); delete its row from "
                              f"{os.path.basename(self.csv)} to run it again, or --overwrite")
        try:
            return row, EpisodeSeries.load(path)
        except (OSError, ValueError, KeyError, TypeError, zipfile.BadZipFile, EOFError) as err:
            # not a series save() wrote (a truncated file: zipfile's own error)
            raise OutputError(f"{path!r} (finished seed {seed}) cannot be read as an episode "
                              f"series: {err}; delete it and its row, or --overwrite") from None

    def add(self, row: dict, series) -> None:
        """Record a finished episode: its series first, so that a row always has one."""
        if series is not None:
            series.save(self._series_path(row["seed"]))
        append_csv_row(self.csv, ROW_FIELDS, row)
        self.added += 1
