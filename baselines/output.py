"""Output directories of tools that write results: checked before anything runs, written as the
run goes, never silently replaced. Shared by :mod:`baselines.evaluate` and other result-writing
CLIs.

- :func:`prepare_out_dir` refuses a path that is a file, cannot be created or written, or is a
  non-empty directory, unless ``overwrite`` (first deletes the files the tool writes, by name,
  and nothing else) or ``resume`` (keeps them, to continue the run they hold).
- :func:`append_csv_row` adds one row and flushes it, so an interrupted run keeps every finished
  row; :func:`read_csv_rows` reads them back for a resume, dropping a torn last line.
- :func:`safe_component` turns a name (a policy's, a scenario's) into one path component that
  cannot leave its parent directory.
"""
from __future__ import annotations

import csv
import fnmatch
import os
import re
import tempfile


class OutputError(ValueError):
    """The output directory cannot take this run (the CLI prints it as one line, exit 2)."""


def prepare_out_dir(path: str, *, overwrite: bool = False, resume: bool = False,
                    patterns: tuple = (), depth: int = 0) -> str:
    """Check (and create) the output directory ``path`` before a run; returns ``path``.

    ``patterns`` are the shell patterns (``fnmatch``) of the files the tool writes, looked for
    in ``path`` and in its subdirectories down to ``depth`` levels; ``overwrite`` deletes exactly
    those (then the subdirectories it leaves empty). ``OutputError`` if ``path`` is a file, cannot
    be created or written, or is not empty while neither ``overwrite`` nor ``resume`` is given.
    """
    if overwrite and resume:
        raise OutputError("give overwrite (--overwrite) or resume (--resume), not both")
    if os.path.exists(path) and not os.path.isdir(path):
        raise OutputError(f"output directory {path!r} is a file, not a directory")
    try:
        os.makedirs(path, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):  # the one test of writability that root obeys
            pass
    except OSError as err:
        raise OutputError(f"output directory {path!r} cannot be written: "
                          f"{err.strerror or err}") from None
    entries = sorted(os.listdir(path))
    if entries and overwrite:
        _clear(path, patterns, depth)
    elif entries and not resume:
        shown = ", ".join(entries[:4]) + (", ..." if len(entries) > 4 else "")
        raise OutputError(f"output directory {path!r} is not empty ({shown}); give --overwrite "
                          "to replace what this tool wrote there, or --resume to continue that "
                          "run, or choose another directory")
    return path


def _clear(path: str, patterns: tuple, depth: int) -> None:
    """Delete the files under ``path`` (to ``depth`` levels) whose names match ``patterns``,
    then the directories this leaves empty; anything else stays."""
    for entry in os.scandir(path):
        if entry.is_dir(follow_symlinks=False):
            if depth > 0:
                _clear(entry.path, patterns, depth - 1)
                if not os.listdir(entry.path):
                    os.rmdir(entry.path)
        elif any(fnmatch.fnmatch(entry.name, p) for p in patterns):
            os.remove(entry.path)


def safe_component(name: str) -> str:
    """``name`` as one path component: every character but letters, digits, ``.``, ``_`` and
    ``-`` becomes ``_``, and leading dots go (no ``..``, no hidden file, never empty)."""
    text = re.sub(r"[^A-Za-z0-9._-]", "_", str(name)).lstrip(".")
    return text or "_"


def append_csv_row(path: str, fields: tuple, row: dict) -> None:
    """Append ``row`` (its ``fields``) to the CSV file ``path``, with a header if the file is
    new, and flush it to the operating system."""
    new = not os.path.exists(path) or os.path.getsize(path) == 0
    with open(path, "a", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=list(fields), lineterminator="\n")
        if new:
            w.writeheader()
        w.writerow({k: row[k] for k in fields})
        f.flush()


def read_csv_rows(path: str, fields: tuple) -> list:
    """The rows (dicts of strings) of the CSV file ``path`` written by :func:`append_csv_row`.

    A last line without its newline is a row torn by an interruption: it is cut off the file
    (its episode runs again). ``OutputError`` if the header is not ``fields``."""
    with open(path, "rb") as f:
        data = f.read()
    if data and not data.endswith(b"\n"):
        data = data[: data.rfind(b"\n") + 1]
        with open(path, "r+b") as f:
            f.truncate(len(data))
    lines = data.decode("utf-8").splitlines()
    if not lines:
        return []
    reader = csv.DictReader(lines)
    if tuple(reader.fieldnames or ()) != tuple(fields):
        raise OutputError(f"{path!r} has columns {reader.fieldnames}, not this tool's "
                          f"{list(fields)}; cannot resume from it")
    return list(reader)


def write_atomic(path: str, data: bytes | str) -> None:
    """Write ``path`` through a temporary file and a rename: a reader (or an interruption) sees
    the old file or the new one, never half of one."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(path)),
                               prefix=".tmp-", suffix=os.path.basename(path))
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode("utf-8") if isinstance(data, str) else data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
