"""Output directories of tools that write results: checked before anything runs, written as the
run goes, never silently replaced. Shared by :mod:`baselines.evaluate` and other result-writing
CLIs.

- :func:`check_out_file` is the same check for a tool that writes one file.
- :func:`prepare_out_dir` refuses a path that is a file, cannot be created or written, or is a
  non-empty directory, unless ``overwrite`` (first deletes the files the tool writes, by name,
  and nothing else) or ``resume`` (keeps them, to continue the run they hold).
- :func:`clear_run` is ``--overwrite`` for a tool that marks its runs with ``run.json``: it
  refuses a directory holding anything but an earlier run of that tool, then deletes that run.
- :func:`append_csv_row` adds one row and flushes it, so an interrupted run keeps every finished
  row; :func:`read_csv_rows` reads them back for a resume, dropping a torn last line.
- :func:`prepare_out_dir` also locks the directory (``flock``), so that a second process, or a
  second thread of this one, writing into it is refused instead of mixing its files with the
  first's; the lock holds until the outermost call decorated with :func:`releases_out_locks`
  during which it was taken returns, or the process ends, however it ends. A run's tree is its
  own: a run into a folder below one another run holds is refused too, and an ``overwrite``
  locks every folder it would delete into before deleting anything.
- :func:`safe_component` turns a name (a policy's, a scenario's) into one path component that
  cannot leave its parent directory.
"""
from __future__ import annotations

import csv
import fnmatch
import functools
import hashlib
import json
import os
import re
import secrets
import shutil
import tempfile
import threading


class OutputError(ValueError):
    """The output directory cannot take this run (the CLI prints it as one line, exit 2)."""


#: the output directories this process holds locked: real path -> (open descriptor, the
#: thread that took the lock)
_LOCKED: dict = {}
_GUARD = threading.Lock()  # over _LOCKED's changes and reads


def lock_out_dir(path: str) -> None:
    """Lock the directory ``path`` for this thread of this process (``flock`` on a descriptor of
    it, which the system drops when the process ends, a kill included); ``OutputError`` if
    another process holds it, or another thread of this one that is still running (``flock``
    knows processes only: threads are told apart here). Again for a directory this thread
    already holds: nothing; one a finished thread held: taken over. Where ``fcntl`` is missing
    (Windows), or the file system takes no ``flock``: nothing, the run goes on unlocked."""
    try:
        import fcntl
    except ImportError:
        return
    key = os.path.realpath(path)
    # the thread itself, not its ident: a finished thread's ident is given to new ones (a thread
    # threading did not start is a _DummyThread, always alive: its locks are never taken over)
    me = threading.current_thread()
    with _GUARD:
        held = _LOCKED.get(key)
        if held is not None:
            # a finished thread's lock stays until a release: what it guarded is no longer
            # being written
            if held[1] is not me and held[1].is_alive():
                raise OutputError(f"output directory {path!r} is in use by another run in "
                                  "this process (a thread holds its lock); wait for that run "
                                  "to end, or choose another directory")
            _LOCKED[key] = (held[0], me)
            return
    try:
        fd = os.open(key, os.O_RDONLY)
    except OSError:  # a directory this user may write but not read: no lock
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise OutputError(f"output directory {path!r} is in use by another run (a process holds "
                          "its lock); wait for that run to end, or choose another "
                          "directory") from None
    except OSError:  # a file system without flock (some network ones): no lock
        os.close(fd)
        return
    with _GUARD:
        if key in _LOCKED:  # another thread took it meanwhile: its descriptor holds the lock
            os.close(fd)
            raise OutputError(f"output directory {path!r} is in use by another run in this "
                              "process (a thread holds its lock); wait for that run to end, "
                              "or choose another directory")
        _LOCKED[key] = (fd, me)
    busy = _locked_ancestor(key, me, fcntl)
    if busy is not None:
        unlock_out_dir(key)
        raise _inside(path, busy)


def _inside(path: str, busy: str) -> OutputError:
    return OutputError(f"output directory {path!r} is inside {busy!r}, which is in use by "
                       "another run (its whole tree may be written or cleared); wait for that "
                       "run to end, or choose another directory")


def _refuse_inside_held(path: str) -> None:
    """:func:`lock_out_dir`'s test of the folders above ``path``, before ``path`` is made: a
    refused run leaves no folder in another run's tree."""
    try:
        import fcntl
    except ImportError:
        return
    busy = _locked_ancestor(os.path.realpath(path), threading.current_thread(), fcntl)
    if busy is not None:
        raise _inside(path, busy)


def lock_tree(path: str, depth: int | None = None) -> list:
    """Lock every folder below ``path``, down to ``depth`` levels (``None``: all; symlinks not
    followed), before a deletion in them, and return them; ``OutputError`` if another run holds
    one (those taken stay held until the releasing call returns, as every lock)."""
    folders = _folders_below(path, depth)
    for d in folders:
        lock_out_dir(d)
    return folders


def _folders_below(path: str, depth: int | None) -> list:
    out = []
    if depth is None or depth > 0:
        for entry in os.scandir(path):
            if entry.is_dir(follow_symlinks=False):
                out.append(entry.path)
                out += _folders_below(entry.path, None if depth is None else depth - 1)
    return out


def remove_trees(paths: list, flag: str = "--overwrite") -> None:
    """Remove each folder of ``paths`` whole, once every folder in all of them is locked
    (``OutputError`` before anything goes, if another run holds one; one naming ``flag`` and
    the folder if a removal fails); the removed folders' locks are then dropped."""
    held = []
    for d in paths:
        lock_out_dir(d)
        held += [d] + lock_tree(d)
    try:
        for d in paths:
            try:
                shutil.rmtree(d)
            except OSError as err:
                raise OutputError(f"{flag}: cannot remove {d!r}: {err.strerror or err}") from None
    finally:
        for d in held:
            if not os.path.isdir(d):
                unlock_out_dir(d)


def _locked_ancestor(key: str, me, fcntl):
    """The nearest folder above ``key`` that another process, or another running thread of
    this one, holds locked, or ``None``. (A run's tree is its own: another run's ``--overwrite``
    of a folder above it would delete its files, and its own of a folder below another's.)
    Tested with a shared lock, which only an exclusive holder refuses, so that two runs into
    sibling folders testing their parent at once do not refuse each other."""
    top = os.path.dirname(key)
    while True:
        with _GUARD:
            held = _LOCKED.get(top)
        if held is not None:
            if held[1] is not me and held[1].is_alive():
                return top
        else:
            try:
                fd = os.open(top, os.O_RDONLY)
            except OSError:
                fd = None
            if fd is not None:
                try:
                    fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
                except BlockingIOError:
                    return top
                except OSError:
                    pass
                finally:
                    os.close(fd)  # closing drops the shared lock
        up = os.path.dirname(top)
        if up == top:
            return None
        top = up


def unlock_out_dir(path: str) -> None:
    """Drop this process's lock of ``path``, if it holds one (for a directory it removed: a
    folder made again at that path is another, unlocked one)."""
    with _GUARD:
        held = _LOCKED.pop(os.path.realpath(path), None)
    if held is not None:
        os.close(held[0])


_DEPTH = threading.local()  # a thread's decorated calls in progress


def releases_out_locks(func):
    """``func`` releases the output directory locks its thread took while it ran when it
    returns or raises, if it is the outermost such call of the thread: a CLI that runs, then
    saves (each decorated too), holds its lock between them. Locks taken before, or by other
    threads, stay."""
    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        depth = getattr(_DEPTH, "n", 0)
        me = threading.current_thread()
        with _GUARD:  # who held what: a lock this call takes over from a finished thread is its
            before = {key: held[1] for key, held in _LOCKED.items()}
        _DEPTH.n = depth + 1
        try:
            return func(*args, **kwargs)
        finally:
            _DEPTH.n = depth
            if depth == 0:
                with _GUARD:
                    for key in [k for k, held in _LOCKED.items()
                                if held[1] is me and before.get(k) is not me]:
                        os.close(_LOCKED.pop(key)[0])
    return wrapper


def check_out_file(path: str, overwrite: bool, flag: str = "--out") -> None:
    """Refuse the one-file output ``path`` before any work (``OutputError``, one line naming
    ``flag``): a directory, an existing file without ``overwrite``, or a folder that cannot be
    created or written."""
    if os.path.isdir(path):
        raise OutputError(f"{flag} {path!r} is a directory; give a file")
    if os.path.lexists(path) and not overwrite:
        raise OutputError(f"{flag} {path!r} exists; give --overwrite to replace it, or another "
                          f"{flag}")
    # created, writable; not locked: other tools' files may share the folder
    prepare_out_dir(os.path.dirname(os.path.abspath(path)), resume=True, lock=False)


def prepare_out_dir(path: str, *, overwrite: bool = False, resume: bool = False,
                    patterns: tuple = (), depth: int = 0, lock: bool = True) -> str:
    """Check (and create) the output directory ``path`` before a run; returns ``path``.

    ``patterns`` are the shell patterns (``fnmatch``) of the files the tool writes, looked for
    in ``path`` and in its subdirectories down to ``depth`` levels; ``overwrite`` deletes exactly
    those (then the subdirectories it leaves empty). ``OutputError`` if ``path`` is a file, cannot
    be created or written, is not empty while neither ``overwrite`` nor ``resume`` is given,
    or (``lock``) is locked by another process or running thread (:func:`lock_out_dir`, taken
    before anything in it is deleted).
    """
    if overwrite and resume:
        raise OutputError("give overwrite (--overwrite) or resume (--resume), not both")
    if os.path.exists(path) and not os.path.isdir(path):
        raise OutputError(f"output directory {path!r} is a file, not a directory")
    if os.path.islink(path) and not os.path.exists(path):
        raise OutputError(f"output directory {path!r} is a symlink to a missing "
                          f"{os.readlink(path)!r}")
    if lock:
        _refuse_inside_held(path)
    try:
        os.makedirs(path, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):  # the one test of writability that root obeys
            pass
    except OSError as err:
        raise OutputError(f"output directory {path!r} cannot be written: "
                          f"{err.strerror or err}") from None
    if lock:
        lock_out_dir(path)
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
    then the directories this leaves empty; anything else stays. Every folder it would delete
    into is locked first (``OutputError`` before anything is deleted, if another run holds one:
    a run into a subfolder)."""
    lock_tree(path, depth)
    _clear_locked(path, patterns, depth)


def _clear_locked(path: str, patterns: tuple, depth: int) -> None:
    for entry in os.scandir(path):
        if entry.is_dir(follow_symlinks=False):
            if depth > 0:
                _clear_locked(entry.path, patterns, depth - 1)
                if not os.listdir(entry.path):
                    os.rmdir(entry.path)
                    unlock_out_dir(entry.path)
        elif any(fnmatch.fnmatch(entry.name, p) for p in patterns):
            os.remove(entry.path)


def clear_run(path: str, layout: tuple, tool: str) -> None:
    """Delete the earlier run of ``tool`` in ``path`` (for ``--overwrite``), or refuse.

    ``layout``: the tool's files as ``/``-separated patterns relative to ``path`` (each part a
    shell pattern, e.g. ``"*/series/seed_*.npz"``). ``OutputError``, with nothing deleted, if
    ``path`` (a directory, created if missing) holds a file or folder no pattern covers, or holds
    anything while its ``run.json`` does not name ``tool``. Else the files go, then the folders
    this leaves empty; ``path`` stays."""
    prepare_out_dir(path, resume=True)  # a writable directory, kept as it is
    files, folders, foreign = [], [], []
    for top, dirs, names in os.walk(path):
        rel = os.path.relpath(top, path)
        parts = () if rel == os.curdir else tuple(rel.split(os.sep))
        for d in list(dirs):
            if os.path.islink(os.path.join(top, d)):  # never followed: a file of its own
                dirs.remove(d)
                names.append(d)
            elif _covers(layout, parts + (d,), folder=True):
                folders.append(os.path.join(top, d))
            else:
                dirs.remove(d)
                foreign.append("/".join(parts + (d,)) + "/")
        for n in names:
            if _covers(layout, parts + (n,), folder=False):
                files.append(os.path.join(top, n))
            else:
                foreign.append("/".join(parts + (n,)))
    if foreign:
        foreign.sort()
        shown = ", ".join(foreign[:4]) + (f", ... ({len(foreign)} in all)" if len(foreign) > 4
                                          else "")
        raise OutputError(f"--overwrite: {path!r} holds files this tool did not write "
                          f"({shown}); move them away or choose another directory")
    if (files or folders) and _run_tool(path) != tool:
        raise OutputError(f"--overwrite: {path!r} holds no run of {tool} (its run.json is "
                          "missing or names another tool); choose another directory")
    for d in folders:  # a run into one of them is refused before anything is deleted
        lock_out_dir(d)
    for f in files:
        os.remove(f)
    for d in sorted(folders, key=len, reverse=True):  # the deepest first
        if not os.listdir(d):
            os.rmdir(d)
            unlock_out_dir(d)


def _covers(layout: tuple, parts: tuple, folder: bool) -> bool:
    """Whether a pattern of ``layout`` names the file ``parts`` (or, for a ``folder``, a path
    below it)."""
    for pattern in layout:
        pat = pattern.split("/")
        if (len(pat) > len(parts) if folder else len(pat) == len(parts)) and \
                all(fnmatch.fnmatchcase(p, q) for p, q in zip(parts, pat)):
            return True
    return False


def _run_tool(path: str):
    """The ``tool`` named by ``path/run.json``, or ``None`` if there is no readable one."""
    try:
        with open(os.path.join(path, "run.json"), encoding="utf-8") as f:
            held = json.load(f)
    except (OSError, ValueError):
        return None
    return held.get("tool") if isinstance(held, dict) else None


#: longest :func:`safe_component` (file systems take 255 bytes; room is left for a ``-2`` suffix)
SAFE_COMPONENT_MAX = 200


def safe_component(name: str) -> str:
    """``name`` as one path component: every character but letters, digits, ``.``, ``_`` and
    ``-`` becomes ``_``, and leading dots go (no ``..``, no hidden file, never empty); a longer
    one than :data:`SAFE_COMPONENT_MAX` keeps its start and ends with a digest of the whole
    name, so that it can be written and two long names stay apart."""
    text = re.sub(r"[^A-Za-z0-9._-]", "_", str(name)).lstrip(".")
    if len(text) > SAFE_COMPONENT_MAX:
        digest = hashlib.sha256(str(name).encode("utf-8", "surrogatepass")).hexdigest()[:16]
        text = f"{text[:SAFE_COMPONENT_MAX - 17]}-{digest}"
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
    the old file or the new one, never half of one. The file gets the mode a plain ``open``
    gives (``0o666`` less the umask). A file that already holds these bytes is left as it is,
    mode and links included (a resumed run that had finished rewrites nothing)."""
    data = data.encode("utf-8") if isinstance(data, str) else data
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    try:
        if os.path.isfile(path) and os.path.getsize(path) == len(data):
            with open(path, "rb") as f:
                if f.read() == data:
                    return
    except OSError:  # unreadable: written anew below, or that write says why not
        pass
    while True:
        # not mkstemp: its files are 0o600 whatever the umask
        tmp = os.path.join(folder, f".tmp-{secrets.token_hex(6)}{os.path.basename(path)}")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0),
                         0o666)
            break
        except FileExistsError:
            continue
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


#: the manifest a whole save writes last (:func:`write_saved`): what :func:`saved_holds` checks
SAVED = "saved.json"


def file_sha256(path: str) -> str | None:
    """The SHA-256 of ``path``'s bytes (hex), ``None`` if it cannot be read."""
    try:
        with open(path, "rb") as f:
            return hashlib.sha256(f.read()).hexdigest()
    except OSError:
        return None


def start_save(folder: str) -> None:
    """Remove ``folder``'s manifest before a save writes anything: an interrupted save leaves
    none, so nothing of it is taken as whole."""
    try:
        os.remove(os.path.join(folder, SAVED))
    except FileNotFoundError:
        pass


#: the libraries whose versions decide a drawing's bytes besides this project's code
DRAWING_LIBRARIES = ("matplotlib", "pillow", "imageio", "numpy")


def drawing_code(modules: tuple) -> dict:
    """What drew a save's plots: each of ``modules`` (dotted names of this project's modules
    whose code draws, found without importing them) by the SHA-256 of its source, and the
    versions of :data:`DRAWING_LIBRARIES`. A resume keeps drawings only when this is unchanged:
    their bytes alone cannot tell that the code that would draw them now draws otherwise."""
    from importlib import metadata, util

    code = {}
    for name in modules:
        spec = util.find_spec(name)
        code[name] = file_sha256(spec.origin) if spec is not None and spec.origin else None
    versions = {}
    for lib in DRAWING_LIBRARIES:
        try:
            versions[lib] = metadata.version(lib)
        except metadata.PackageNotFoundError:
            versions[lib] = None
    return {"modules": code, "libraries": versions}


def plots_need(draw: bool, flag: str = "--no-plots") -> str | None:
    """``None``, or a one-line message when plots are to be drawn (``draw``) and matplotlib is
    not installed: a CLI says it before any episode runs, not with a traceback after them."""
    from importlib import util

    if draw and util.find_spec("matplotlib") is None:
        return (f"the plots need matplotlib, which is not installed: pip install -e '.[render]' "
                f"(or pass {flag})")
    return None


def write_saved(folder: str, paths: list, drawn_by: dict | None = None, **flags) -> str:
    """``folder/saved.json``, written last by a whole save: each of ``paths`` (inside
    ``folder``) by its SHA-256, ``flags`` (what the save was asked to draw) and ``drawn_by``
    (:func:`drawing_code` of what drew it, ``None`` when nothing was drawn)."""
    files = {os.path.relpath(p, folder): file_sha256(p) for p in paths}
    path = os.path.join(folder, SAVED)
    write_atomic(path, json.dumps({"files": files, "drawn_by": drawn_by, **flags}, indent=1,
                                  sort_keys=True) + "\n")
    return path


def saved_holds(folder: str, texts: dict, needed: list = (), drawn_by: dict | None = None,
                **flags) -> bool:
    """Whether ``folder``'s last whole save (its manifest) is what a save would write now:
    every file it lists is there with the same bytes, each ``texts`` entry (name -> the text a
    save would write) is among them with those bytes, each of ``needed`` (paths) is listed,
    every ``flags`` entry is as it was for it (what it drew, no more and no less), and what drew
    it is ``drawn_by`` (the same code and libraries, :func:`drawing_code`). A resume that would
    write the same files again keeps them instead."""
    try:
        with open(os.path.join(folder, SAVED), encoding="utf-8") as f:
            saved = json.load(f)
        files = dict(saved["files"])
    except (OSError, ValueError, KeyError, TypeError):
        return False
    if saved.get("drawn_by") != drawn_by:
        return False
    for name, text in texts.items():
        if files.get(name) != hashlib.sha256(text.encode("utf-8")).hexdigest():
            return False
    if any(os.path.relpath(p, folder) not in files for p in needed):
        return False
    if any(bool(saved.get(flag, False)) != bool(want) for flag, want in flags.items()):
        return False
    return all(file_sha256(os.path.join(folder, name)) == digest
               for name, digest in files.items())
