"""A second process for the first compile of a step kernel (the first run, issue 7).

Numba types a kernel's callees one after another, on one core. When a kernel's first compile
starts (the first-run notice fires), :func:`start` launches ``python -m envs.core.warm KIND``,
which compiles the callees the kernel reaches last and calls rather than inlines (the errors of
SPEC 7 first, then the obstacles' insertion, the nearest-k selection, the kept nearby order's
sort and the grid's visit) with the argument types the kernel passes, into the same cache; the
kernel, reaching them, loads them instead of compiling them. A callee that both processes compile is compiled twice, which costs
time and nothing else (numba writes its cache files atomically). Results never depend on it. It
is skipped on one core, with ``NUMBA_DISABLE_JIT=1``, and when
``RIGID_BODY_SYNC_COMPILE_HELPER=0``.
"""
from __future__ import annotations

import os
import subprocess
import sys
import threading

import numpy as np

from . import CACHE_DIR
from .metrics import errors_env_small_ws, errors_env_ws, errors_workspace_jit
from .neighbours import search_structure, visit
from .sensing import _insert, _k_nearest, _sort_hinted, sense_workspace_jit

KINDS = ("small", "full")
_started = set()
_lock = threading.Lock()
#: the helper processes started here
helpers = []


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def start(kind: str):
    """Launch the helper for the ``kind`` kernels ("small" or "full") once per process; return
    its ``Popen``, or ``None`` when it is skipped or already started."""
    if kind not in KINDS:
        raise ValueError(f"warm: kind must be one of {KINDS}, got {kind!r}")
    from numba import config

    if (os.environ.get("RIGID_BODY_SYNC_COMPILE_HELPER", "1") == "0" or config.DISABLE_JIT
            or _cores() < 2):
        return None
    with _lock:
        if kind in _started:
            return None
        _started.add(kind)
    env = dict(os.environ)
    if CACHE_DIR:
        env["NUMBA_CACHE_DIR"] = CACHE_DIR  # where this process's locator writes
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env["PYTHONPATH"] = os.pathsep.join([root] + [p for p in [env.get("PYTHONPATH")] if p])
    try:
        proc = subprocess.Popen([sys.executable, "-m", "envs.core.warm", kind], env=env,
                                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
    except OSError:
        return None
    helpers.append(proc)
    # reap it when it ends, so a long-running caller keeps no zombie process
    threading.Thread(target=proc.wait, daemon=True).start()
    return proc


def leaves(kind: str):
    """The helper's calls for ``kind``, in the order it makes them (the reverse of the kernel's),
    on a tiny problem whose arrays have the kernel's types (its workspaces' own). The scan, the
    avoidance term and the SE(3) step are inlined into the kernels (``inline="always"``), so a
    compile of their own would serve no kernel."""
    n, k_near, k_obs = 4, 2, 1
    p = np.zeros((n, 3))
    R = np.tile(np.eye(3), (n, 1, 1))
    off = np.zeros((n, 3))
    ews = errors_workspace_jit(n)
    sws = sense_workspace_jit(n, k_near, k_obs)
    buf_j, buf_d2, sel_j, sel_d2, rank, top_d, top_j, otop_d, otop_j, lo, hi, nb, nid, npos = \
        sws[:14]
    calls = [lambda: (errors_env_small_ws if kind == "small" else errors_env_ws)(p, R, off, ews),
             lambda: _insert(otop_d, otop_j, 0, k_obs, 1.0, 0),
             lambda: _k_nearest(buf_j, buf_d2, 0, k_near, 1.0, sel_j, sel_d2, rank, top_d,
                                top_j)]
    # the kept nearby order's sort: run on the all-pairs search only, but compiled into every
    # kernel that inlines the sensing
    order = np.zeros((n, 1 + k_near), np.int64)
    calls.append(lambda: _sort_hinted(buf_j, 0, sws[14], order[0], top_d, top_j))
    if kind == "full":  # the few-bodies kernels' all-pairs visit is inlined
        calls.append(lambda: visit(0, 0, p, search_structure(p, 1.0, False), lo, hi, nb, nid,
                                   npos, 0))
    return calls


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1 or args[0] not in KINDS:
        print(f"usage: python -m envs.core.warm {{{','.join(KINDS)}}}", file=sys.stderr)
        return 2
    for call in leaves(args[0]):
        call()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
