"""The compiled step of :class:`envs.core.batch.BatchSim`: one call a step for every env.

It decodes the padded actions into body twists (SPEC 4), integrates them exactly on SE(3)
(SPEC 2), senses (layout.py), scores ``V_i`` (SPEC 6), measures the errors (SPEC 7), computes the
rewards (``reward_mode``, documented in :mod:`envs.core.batch`) and updates the step counts and
episode flags; told ``sense_only``, it senses the envs of a reset. ``_FULL`` and ``_SMALL`` are
the (serial, threads) kernels for any number of bodies and for few; with threads, contiguous runs
of envs go to numba's threads, each env by the same code on its own data (bit-identical to one
thread); :func:`_kernel_bodies` splits a lone large env's bodies between them instead. The
constants are packed into one float and one int array (:func:`_pack`): each array argument costs
~50 ns to pass, which matters for small envs.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from . import LEAF
from .metrics import (SMALL_BODIES, errors_attitudes, errors_env_small_ws, errors_env_ws,
                      errors_positions, errors_workspace_jit)
from .neighbours import (GRID_MIN_BODIES, all_pairs_structure, search_structure, visit,
                         visit_all_pairs)
from .sensing import graph_share, graph_shares, sense_env_ws, sense_workspace_jit
from .spread_search import _spread_angle_threads
from .so3 import se3_step_scalars

REWARD_CODES = {"potential": 0, "progress": 1, "global": 2, "log_progress": 3}


# Layout of the packed constants (the kernel takes few arguments: each costs ~50 ns to unbox).
_F_DT, _F_R, _F_RAVOID, _F_S, _F_CATT, _F_UCAP, _F_SCALE, _F_EFFORT, _F_PENALTY, _F_LOGC = \
    range(10)
_F_VC = 10  # v_c (3), then w_c (3)
_F_ARRAYS = 16  # then basis (n, 6, 6), offsets (n, 3), weights (nnz), centres (K, 3), radii (K)
_I_COLL, _I_KNEAR, _I_KOBS, _I_MAXDEG, _I_GRID, _I_MODE, _I_MAXSTEPS, _I_K, _I_NNZ, _I_EVERY = \
    range(10)
_I_ARRAYS = 10  # then indptr (n + 1), nbr (nnz)


def _pack(cfg, basis, csr, force_grid, k_near, metrics_every):
    """Float and int constants of ``cfg`` for the kernels, in the layout above."""
    indptr, nbr, wts = csr
    fc = np.concatenate([
        [cfg.dt, cfg.collision_radius, cfg.avoidance_radius, cfg.sensing_radius, cfg.c_att,
         cfg.u_cap, cfg.reward_scale, cfg.effort_weight, cfg.collision_penalty,
         cfg.log_progress_c],
        cfg.v_c, cfg.w_c, np.ravel(basis), np.ravel(cfg.offsets), wts,
        np.ravel(cfg.obstacle_centres), cfg.obstacle_radii]).astype(np.float64)
    ic = np.concatenate([
        [int(cfg.collisions), k_near, cfg.n_obstacle_slots, cfg.graph.max_degree,
         int(force_grid), REWARD_CODES[cfg.reward_mode], cfg.max_steps,
         len(cfg.obstacle_radii), len(nbr), metrics_every], indptr, nbr]).astype(np.int64)
    return fc, ic


def _unpack(fc, ic, n):
    """The constants of :func:`_pack` as a tuple (views into ``fc``/``ic``)."""
    K = ic[_I_K]
    nnz = ic[_I_NNZ]
    o = _F_ARRAYS
    basis = fc[o:o + 36 * n].reshape((n, 6, 6))
    o += 36 * n
    offsets = fc[o:o + 3 * n].reshape((n, 3))
    o += 3 * n
    wts = fc[o:o + nnz]
    o += nnz
    centres = fc[o:o + 3 * K].reshape((K, 3))
    o += 3 * K
    radii = fc[o:o + K]
    indptr = ic[_I_ARRAYS:_I_ARRAYS + n + 1]
    nbr = ic[_I_ARRAYS + n + 1:_I_ARRAYS + n + 1 + nnz]
    return (basis, offsets, wts, centres, radii, indptr, nbr, fc[_F_VC:_F_VC + 3],
            fc[_F_VC + 3:_F_VC + 6])


_unpack_jit = njit(cache=True, nogil=True)(_unpack)


@njit(cache=True, nogil=True, inline="always")
def _workspace(n, k_near, k_obs):
    """Scratch of :func:`_run_envs_full` and :func:`_run_envs_small`, reusable across envs
    (one per thread)."""
    return (np.empty(6), np.empty(n), np.empty(n),
            sense_workspace_jit(n, k_near, k_obs), errors_workspace_jit(n))


# The per-env stages (_move, _sense_*, _score) are LEAF functions, called once per env: an inline
# function binds each array argument anew at every call, two atomic reference counts per array
# (~190 per env-step before, ~1.4 us of a 10-body env's 4.5 us). inline="always" is kept where a
# body runs once per kernel call or thread (_workspace, _serial, _threaded), inside a
# LEAF function (_sense, sense_env_ws; the few-bodies kernels' whole env loop, _run_envs_small,
# where no call per env is left), or for a large env (_env_step_split, errors_env_ws);
# _errors_due and the errors' call in _run_envs_full are what the 14 counts left per env come from
# in the full kernels.
@njit(**LEAF)
def _move(e, i0, i1, p, R, actions, basis, dt, twist, V, Vprev, effort, a):
    """Bodies ``i0 <= i < i1`` of env ``e``: decode the actions, integrate on SE(3), and keep
    each body's effort and previous ``V_i``; ``a`` is scratch."""
    for i in range(i0, i1):
        # decode: twist = basis_i @ clip(a, -1, 1)  (SPEC 4)
        for c in range(6):
            x = actions[e, i, c]
            a[c] = -1.0 if x < -1.0 else (1.0 if x > 1.0 else x)
        for k in range(6):
            acc = 0.0
            for c in range(6):
                acc += basis[i, k, c] * a[c]
            twist[e, i, k] = acc
        # entries, not row views: a view per body costs two atomic reference counts
        (p[e, i, 0], p[e, i, 1], p[e, i, 2], R[e, i, 0, 0], R[e, i, 0, 1], R[e, i, 0, 2],
         R[e, i, 1, 0], R[e, i, 1, 1], R[e, i, 1, 2], R[e, i, 2, 0], R[e, i, 2, 1],
         R[e, i, 2, 2]) = se3_step_scalars(
            R[e, i, 0, 0], R[e, i, 0, 1], R[e, i, 0, 2], R[e, i, 1, 0], R[e, i, 1, 1],
            R[e, i, 1, 2], R[e, i, 2, 0], R[e, i, 2, 1], R[e, i, 2, 2], p[e, i, 0], p[e, i, 1],
            p[e, i, 2], twist[e, i, 0], twist[e, i, 1], twist[e, i, 2], twist[e, i, 3],
            twist[e, i, 4], twist[e, i, 5], dt)
        s = 0.0
        for k in range(6):
            s += twist[e, i, k] * twist[e, i, k]
        effort[i] = s * dt
        Vprev[i] = V[e, i]


@njit(cache=True, nogil=True, inline="always")
def _sense(e, pos0, pos1, p, R, fc, ic, arrs, obs, V, clear, hit, grid, visitor, sws,
           graph_done, order):
    """:func:`~envs.core.sensing.sense_env_ws` of env ``e``'s search positions
    ``pos0 <= pos < pos1``."""
    basis, offsets, wts, centres, radii, indptr, nbr, v_c, w_c = arrs
    sense_env_ws(p[e], R[e], offsets, indptr, nbr, wts, centres, radii, v_c, w_c, fc[_F_R],
                 fc[_F_RAVOID], fc[_F_S], fc[_F_CATT], fc[_F_UCAP], ic[_I_COLL] != 0,
                 ic[_I_KNEAR], ic[_I_KOBS], ic[_I_MAXDEG], obs[e], V[e], clear[e], hit[e],
                 grid, visitor, pos0, pos1, sws, graph_done, order[e])


@njit(**LEAF)
def _graph_part(e, i0, i1, p, R, fc, arrs, obs, V):
    """:func:`~envs.core.sensing.graph_shares` of env ``e``'s bodies ``i0 <= i < i1``: the
    first pass of the grid path, before :func:`_sense_grid`."""
    basis, offsets, wts, centres, radii, indptr, nbr, v_c, w_c = arrs
    graph_shares(p[e], R[e], offsets, indptr, nbr, wts, v_c, w_c, fc[_F_CATT], obs[e], V[e], i0,
                 i1)


@njit(**LEAF)
def _graph_part_of(e, pos0, pos1, rank, p, R, fc, arrs, obs, V):
    """:func:`_graph_part` of the bodies at search positions ``pos0 <= pos < pos1`` (``rank``:
    a body's position; empty: positions are indices), in index order, so that the thread that
    senses a body writes its graph block too: a row written by one thread and then by another
    moves between the cores' caches (measured: ~1.5x the sensing cost a body on 2 threads at
    1,000 bodies)."""
    basis, offsets, wts, centres, radii, indptr, nbr, v_c, w_c = arrs
    if rank.shape[0] == 0:
        graph_shares(p[e], R[e], offsets, indptr, nbr, wts, v_c, w_c, fc[_F_CATT], obs[e], V[e],
                     pos0, pos1)
        return
    Pe = p[e]
    Re = R[e]
    oe = obs[e]
    Ve = V[e]
    for i in range(rank.shape[0]):
        if pos0 <= rank[i] < pos1:
            Ve[i] = graph_share(i, Pe, Re, offsets, indptr, nbr, wts, v_c, w_c, fc[_F_CATT], oe)


@njit(**LEAF)
def _sense_grid_own(e, pos0, pos1, p, R, fc, ic, arrs, obs, Vo, clo, hio, grid, sws, unkept):
    """:func:`_sense_grid` of env ``e`` writing ``V``, clearances and hits into one thread's own
    rows ``Vo``, ``clo``, ``hio`` (n,), after :func:`_graph_part_of` into ``Vo``; no nearby
    order is kept (``unkept``: (0, 0))."""
    basis, offsets, wts, centres, radii, indptr, nbr, v_c, w_c = arrs
    sense_env_ws(p[e], R[e], offsets, indptr, nbr, wts, centres, radii, v_c, w_c, fc[_F_R],
                 fc[_F_RAVOID], fc[_F_S], fc[_F_CATT], fc[_F_UCAP], ic[_I_COLL] != 0,
                 ic[_I_KNEAR], ic[_I_KOBS], ic[_I_MAXDEG], obs[e], Vo, clo, hio,
                 grid, visit, pos0, pos1, sws, True, unkept)


# A split env's errors, per body, against its sensing (at 1,000 bodies, compact attitudes: e_p
# 14 us, the attitudes' part of e_R 33 us, sensing 590 us on one thread): what the first and the
# last thread's runs are shortened by. They only balance the threads; results do not depend on
# them.
_W_POS = 0.025
_W_ATT = 0.055


@njit(cache=True, nogil=True)
def _runs(n, chunks, w_first, w_last):
    """Bounds ``b`` (chunks + 1,) of ``chunks`` runs of ``n`` bodies, ``b[0] = 0``,
    ``b[chunks] = n``: even shares of ``n (1 + w_first + w_last)`` units, less ``n w_first`` for
    the first run and ``n w_last`` for the last (extra work of those threads, per body)."""
    b = np.empty(chunks + 1, np.int64)
    b[0] = 0
    share = n * (1.0 + w_first + w_last) / chunks
    acc = 0.0
    for c in range(chunks):
        acc += share - (n * w_first if c == 0 else 0.0) - (n * w_last if c == chunks - 1 else 0.0)
        b[c + 1] = min(n, max(b[c], int(acc + 0.5)))
    b[chunks] = n
    return b


@njit(**LEAF)
def _gather_own(e, i0, i1, rank, bounds, Vs, cls, hs, V, clear, hit):
    """Bodies ``i0 <= i < i1`` of env ``e``: ``V``, clearance and hit from the rows of the
    thread that sensed them (thread ``c`` senses the positions ``bounds[c] <= pos <
    bounds[c + 1]``; ``rank``: a body's position, empty: positions are indices)."""
    for i in range(i0, i1):
        pos = rank[i] if rank.shape[0] > 0 else i
        c = 0
        while pos >= bounds[c + 1]:
            c += 1
        V[e, i] = Vs[c, i]
        clear[e, i] = cls[c, i]
        hit[e, i] = hs[c, i]


# One sensing function per neighbour search, not the visitor as an argument: a compiled function
# would then take a dispatcher in its signature.
@njit(**LEAF)
def _sense_grid(e, pos0, pos1, p, R, fc, ic, arrs, obs, V, clear, hit, grid, sws, order):
    """:func:`_sense` with the grid's visitor (or all pairs, on its marker), after
    :func:`_graph_part` of every body (which :func:`_sense_grid_env` runs first)."""
    _sense(e, pos0, pos1, p, R, fc, ic, arrs, obs, V, clear, hit, grid, visit, sws, True, order)


@njit(**LEAF)
def _sense_grid_env(e, pos0, pos1, p, R, fc, ic, arrs, obs, V, clear, hit, grid, sws, order):
    """Env ``e``'s sensing on the grid path, for one thread (``pos0, pos1`` = ``0, n``): the
    graph pass in index order, then the search's pass in cell order."""
    _graph_part(e, pos0, pos1, p, R, fc, arrs, obs, V)
    _sense_grid(e, pos0, pos1, p, R, fc, ic, arrs, obs, V, clear, hit, grid, sws, order)


@njit(**LEAF)
def _sense_all_pairs(e, pos0, pos1, p, R, fc, ic, arrs, obs, V, clear, hit, grid, sws, order):
    """:func:`_sense` checking all pairs (the few-bodies kernels, through its inline copy in
    :func:`_run_envs_small`: the grid is not compiled), each body's graph block written as it is
    visited (in index order already)."""
    _sense(e, pos0, pos1, p, R, fc, ic, arrs, obs, V, clear, hit, grid, visit_all_pairs, sws,
           False, order)


@njit(cache=True, nogil=True, inline="always")
def _errors_due(e, sense_only, ic, t):
    """Whether env ``e`` measures its errors now (every ``metrics_every`` steps, and at reset)."""
    every = ic[_I_EVERY]
    return sense_only or every == 1 or (t[e] + 1) % every == 0


@njit(**LEAF)
def _score(e, fc, ic, V, hit, rew, t, ncoll, terminated, truncated, Vprev, effort):
    """Env ``e`` after its bodies moved and sensed (and its errors were measured): rewards, step
    and collision counts and episode flags."""
    n = V.shape[1]
    dt = fc[_F_DT]
    scale = fc[_F_SCALE]
    effort_w = fc[_F_EFFORT]
    penalty = fc[_F_PENALTY]
    log_c = fc[_F_LOGC]
    mode = ic[_I_MODE]
    if mode == 2:
        tot = 0.0
        for i in range(n):
            tot += scale * V[e, i] * dt + effort_w * effort[i] + (penalty if hit[e, i] else 0.0)
        for i in range(n):
            rew[e, i] = -tot / n
    else:
        for i in range(n):
            if mode == 0:
                x = -scale * V[e, i] * dt
            elif mode == 1:
                x = scale * (Vprev[i] - V[e, i])
            else:
                x = scale * (math.log(Vprev[i] + log_c) - math.log(V[e, i] + log_c))
            x -= effort_w * effort[i]
            if hit[e, i]:
                x -= penalty
            rew[e, i] = x
    nh = 0
    for i in range(n):
        nh += hit[e, i]
    t[e] += 1
    ncoll[e] += nh
    terminated[e] = nh > 0
    truncated[e] = t[e] >= ic[_I_MAXSTEPS] and nh == 0


@njit(cache=True, nogil=True, inline="always")
def _env_step_split(e, chunks, sense_only, p, R, actions, fc, ic, arrs, twist, obs, V, clear, hit,
                    ep, eR, rew, t, ncoll, terminated, truncated, ws):
    """:func:`_run_envs_full` for env ``e`` with its bodies split into
    ``chunks`` runs of indices moved, then runs of search positions sensed (graph blocks first),
    by numba's threads, each run with its own scratch; then the errors (a spread attitude cloud's
    search on the threads too) and the rewards. Each body's results depend on its own data only,
    and the errors are exact, so all are the serial ones bit for bit."""
    n = p.shape[1]
    a, Vprev, effort, sws, ews = ws
    k_near = ic[_I_KNEAR]
    k_obs = ic[_I_KOBS]
    if not sense_only:
        for c in prange(chunks):
            _move(e, c * n // chunks, (c + 1) * n // chunks, p, R, actions, arrs[0], fc[_F_DT],
                  twist, V, Vprev, effort, np.empty(6))
    grid = search_structure(p[e], fc[_F_S], ic[_I_GRID] != 0)
    due = _errors_due(e, sense_only, ic, t)
    # each thread senses a run of positions, graph blocks included, and writes V, clearances and
    # hits into its own rows, gathered after: bodies of a run are spread over the index range,
    # and writes of two threads to one cache line (8 bodies' V) cost ~0.3x the sensing
    # (measured at 1,000 bodies on 2 threads), as did a row written by two threads. The first
    # thread then finds e_p, the last the attitudes' part of e_R, each with a shorter run
    bounds = _runs(n, chunks, _W_POS if due else 0.0, _W_ATT if due else 0.0)
    Vs = np.empty((chunks, 1, n))  # Vs[c] is a one-env V for _graph_part_of
    cls = np.empty((chunks, n))
    hs = np.empty((chunks, n), np.bool_)
    out = np.zeros(2)
    compact = np.ones(1, np.bool_)
    unkept = np.empty((0, 0), np.int64)
    for c in prange(chunks):
        _graph_part_of(np.int64(0), bounds[c], bounds[c + 1], grid[2], p[e:e + 1], R[e:e + 1],
                       fc, arrs, obs[e:e + 1], Vs[c])
        _sense_grid_own(e, bounds[c], bounds[c + 1], p, R, fc, ic, arrs, obs, Vs[c, 0], cls[c],
                        hs[c], grid, sense_workspace_jit(n, k_near, k_obs), unkept)
        if due and c == 0:
            out[0] = errors_positions(p[e], arrs[1], ews)
        if due and c == chunks - 1:
            out[1], compact[0] = errors_attitudes(R[e], ews)
    for c in prange(chunks):
        _gather_own(e, bounds[c], bounds[c + 1], grid[2], bounds, Vs[:, 0], cls, hs, V, clear,
                    hit)
    if due:
        if not compact[0]:  # a spread cloud: its search on the threads
            out[1] = _spread_angle_threads(ews[5], ews[6], chunks)
        ep[e] = out[0]
        eR[e] = out[1]
    if not sense_only:
        _score(e, fc, ic, V, hit, rew, t, ncoll, terminated, truncated, Vprev, effort)


# The few-bodies kernels' stages as inline copies, for _run_envs_small only: compiled into it
# (and cached with it). Not cached on their own: numba's cache index keys an entry on the
# function's bytecode and signature, not its options, so a copy compiled standalone would share
# entries with its LEAF original.
# (getattr: under NUMBA_DISABLE_JIT njit returns the plain function, which has no py_func)
_move_inl = njit(nogil=True, inline="always")(getattr(_move, "py_func", _move))
_sense_all_pairs_inl = njit(nogil=True, inline="always")(
    getattr(_sense_all_pairs, "py_func", _sense_all_pairs))
_errors_small_inl = njit(nogil=True, inline="always")(
    getattr(errors_env_small_ws, "py_func", errors_env_small_ws))
_score_inl = njit(nogil=True, inline="always")(getattr(_score, "py_func", _score))


@njit(**LEAF)
def _run_envs_small(e0, e1, sense_only, active, auto, p, R, actions, fc, ic, arrs, twist, obs, V,
                    clear, hit, ep, eR, rew, t, ncoll, terminated, truncated, order, ws, grid):
    """:func:`_run_envs_full` for the few-bodies kernels (all pairs, ``grid`` the marker), with
    every stage inlined into this one function, which counts no references (``LEAF``): a call
    per env and stage passed ~60 array structs by value, ~8 % of a 10-body step (measured: the
    1,024 x 10-body step took 0.86-0.97x as long on one thread). The same loop as
    :func:`_run_envs_full`, written out again: numba does not inline a function passed as an
    argument."""
    n = p.shape[1]
    a, Vprev, effort, sws, ews = ws
    basis = arrs[0]
    offsets = arrs[1]
    dt = fc[_F_DT]
    first = np.int64(0)
    for e in range(e0, e1):
        if (auto and not (terminated[e] or truncated[e])) or (not auto and active[e]):
            if not sense_only:
                _move_inl(e, first, n, p, R, actions, basis, dt, twist, V, Vprev, effort, a)
            _sense_all_pairs_inl(e, first, n, p, R, fc, ic, arrs, obs, V, clear, hit, grid, sws,
                                 order)
            if _errors_due(e, sense_only, ic, t):
                ep[e], eR[e] = _errors_small_inl(p[e], R[e], offsets, ews)
            if not sense_only:
                _score_inl(e, fc, ic, V, hit, rew, t, ncoll, terminated, truncated, Vprev, effort)


@njit(cache=True, nogil=True)
def _run_envs_full(e0, e1, sense_only, active, auto, p, R, actions, fc, ic, arrs, twist, obs, V,
                   clear, hit, ep, eR, rew, t, ncoll, terminated, truncated, order, ws, grid):
    """Envs ``e0 <= e < e1`` that are due (``auto``: not done; else flagged in ``active``): one
    step each, bookkeeping included, or (``sense_only``, after a reset) their observations,
    ``V``, clearances, hits and errors only; the full kernels' loop, with the neighbour search
    built per env (``grid``, the all-pairs marker, is only its starting value: one signature
    with :func:`_run_envs_small` for :func:`_serial`) and the pruned errors. One call per kernel
    call or thread, so it may allocate (the search) and count references."""
    n = p.shape[1]
    a, Vprev, effort, sws, ews = ws
    basis = arrs[0]
    offsets = arrs[1]
    dt = fc[_F_DT]
    # np.int64(0), not 0: a literal would compile _move and sense once more, for Literal[int](0)
    first = np.int64(0)
    for e in range(e0, e1):
        if (auto and not (terminated[e] or truncated[e])) or (not auto and active[e]):
            if not sense_only:
                _move(e, first, n, p, R, actions, basis, dt, twist, V, Vprev, effort, a)
            grid = search_structure(p[e], fc[_F_S], ic[_I_GRID] != 0)
            _sense_grid_env(e, first, n, p, R, fc, ic, arrs, obs, V, clear, hit, grid, sws, order)
            if _errors_due(e, sense_only, ic, t):
                ep[e], eR[e] = errors_env_ws(p[e], R[e], offsets, ews)
            if not sense_only:
                _score(e, fc, ic, V, hit, rew, t, ncoll, terminated, truncated, Vprev, effort)


@njit(cache=True, nogil=True, inline="always")
def _serial(run, sense_only, active, auto, p, R, actions, fc, ic, twist, obs, V, clear, hit, ep,
            eR, rew, t, ncoll, terminated, truncated, order):
    """Every env by ``run`` (:func:`_run_envs_full` or :func:`_run_envs_small`), one thread."""
    n = p.shape[1]
    arrs = _unpack_jit(fc, ic, n)
    ws = _workspace(n, ic[_I_KNEAR], ic[_I_KOBS])
    # a run-time bool, not False: a literal would compile all_pairs_structure once more
    grid = all_pairs_structure(p[0], fc[_F_S], ic[_I_GRID] != 0)
    run(0, p.shape[0], sense_only, active, auto, p, R, actions, fc, ic, arrs, twist, obs, V, clear,
        hit, ep, eR, rew, t, ncoll, terminated, truncated, order, ws, grid)


@njit(cache=True, nogil=True, inline="always")
def _threaded(run, chunks, sense_only, active, auto, p, R, actions, fc, ic, twist, obs, V, clear,
              hit, ep, eR, rew, t, ncoll, terminated, truncated, order):
    """:func:`_serial` with contiguous runs of envs on ``chunks`` of numba's threads, each with
    its own scratch (the all-pairs marker is only read)."""
    n = p.shape[1]
    E = p.shape[0]
    arrs = _unpack_jit(fc, ic, n)
    grid = all_pairs_structure(p[0], fc[_F_S], ic[_I_GRID] != 0)
    for c in prange(chunks):
        ws = _workspace(n, ic[_I_KNEAR], ic[_I_KOBS])
        run(c * E // chunks, (c + 1) * E // chunks, sense_only, active, auto, p, R, actions, fc,
            ic, arrs, twist, obs, V, clear, hit, ep, eR, rew, t, ncoll, terminated, truncated,
            order, ws, grid)


@njit(cache=True, nogil=True)
def _kernel(sense_only, active, auto, p, R, actions, fc, ic, twist, obs, V, clear, hit, ep, eR,
            rew, t, ncoll, terminated, truncated, order):
    """:func:`_run_envs_full` for every env flagged in ``active`` (``auto``: every env not done)."""
    _serial(_run_envs_full, sense_only, active, auto, p, R, actions, fc, ic, twist, obs, V, clear,
            hit, ep, eR, rew, t, ncoll, terminated, truncated, order)


@njit(cache=True, nogil=True, parallel=True)
def _kernel_parallel(chunks, sense_only, active, auto, p, R, actions, fc, ic, twist, obs, V, clear,
                     hit, ep, eR, rew, t, ncoll, terminated, truncated, order):
    """:func:`_kernel` with the envs split into ``chunks`` contiguous runs stepped by numba's
    threads, each with its own scratch: every env is computed by the same code on the same data
    as in the serial kernel, so results are bit-identical."""
    _threaded(_run_envs_full, chunks, sense_only, active, auto, p, R, actions, fc, ic, twist, obs,
              V, clear, hit, ep, eR, rew, t, ncoll, terminated, truncated, order)


@njit(cache=True, nogil=True)
def _kernel_small(sense_only, active, auto, p, R, actions, fc, ic, twist, obs, V, clear, hit, ep,
                  eR, rew, t, ncoll, terminated, truncated, order):
    """:func:`_kernel` for at most ``SMALL_BODIES`` bodies and no forced grid: all pairs."""
    _serial(_run_envs_small, sense_only, active, auto, p, R, actions, fc, ic, twist, obs, V, clear,
            hit, ep, eR, rew, t, ncoll, terminated, truncated, order)


@njit(cache=True, nogil=True, parallel=True)
def _kernel_parallel_small(chunks, sense_only, active, auto, p, R, actions, fc, ic, twist, obs, V,
                           clear, hit, ep, eR, rew, t, ncoll, terminated, truncated, order):
    """:func:`_kernel_parallel` for what :func:`_kernel_small` serves."""
    _threaded(_run_envs_small, chunks, sense_only, active, auto, p, R, actions, fc, ic, twist, obs,
              V, clear, hit, ep, eR, rew, t, ncoll, terminated, truncated, order)


@njit(cache=True, nogil=True, parallel=True)
def _kernel_bodies(chunks, sense_only, active, auto, p, R, actions, fc, ic, twist, obs, V, clear,
                   hit, ep, eR, rew, t, ncoll, terminated, truncated, order):
    """:func:`_kernel` with each env's bodies split between ``chunks`` threads
    (:func:`_env_step_split`): for an env too large to wait for one thread, bit-identical."""
    n = p.shape[1]
    arrs = _unpack_jit(fc, ic, n)
    ws = _workspace(n, ic[_I_KNEAR], ic[_I_KOBS])
    for e in range(p.shape[0]):
        if (auto and not (terminated[e] or truncated[e])) or (not auto and active[e]):
            _env_step_split(e, chunks, sense_only, p, R, actions, fc, ic, arrs, twist, obs, V,
                            clear, hit, ep, eR, rew, t, ncoll, terminated, truncated, ws)


#: from this many bodies a lone env's bodies are split between the threads (_kernel_bodies)
SPLIT_MIN_BODIES = 64  # measured: 1.15x at 64 bodies, 1.35x at 100, 1.7x at 256 (quiet machine)
#: the kernels by their search: (serial, threads), for any number of bodies / for few
_FULL = (_kernel, _kernel_parallel)
_SMALL = (_kernel_small, _kernel_parallel_small)
# all pairs below the grid's threshold, every pair of the errors: both as the full kernel does
if not SMALL_BODIES < min(GRID_MIN_BODIES, SPLIT_MIN_BODIES):
    raise ImportError("envs.core.step_kernel: the few-bodies kernel would skip the grid it "
                      "must use")
if SMALL_BODIES > 63:  # sensing._sort_hinted holds a body's candidates as bits of an int64
    raise ImportError("envs.core.step_kernel: SMALL_BODIES exceeds the nearby order's 63-bit mask")
