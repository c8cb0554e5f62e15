"""``BatchSim``: the whole simulation on a batch of envs x bodies, no Gymnasium or PettingZoo.

One compiled call per step decodes the padded actions into body twists (SPEC 4), integrates them
exactly on SE(3) (SPEC 2), senses (layout.py), scores ``V_i`` (SPEC 6), measures the errors
(SPEC 7), computes rewards and updates the step counts and episode flags, for every env; the same
kernel, told ``sense_only``, senses the envs of a reset. With ``threads > 1`` its ``prange``
version steps contiguous runs of envs on numba's threads, each env by the same code on its own
data (bit-identical to one thread). Its constants are packed into one float and one int array
(:func:`_pack`): each array argument costs ~50 ns to pass, which matters for small envs. Rewards
(``reward_mode``):

- ``potential``: ``r_i = -reward_scale * V_i * dt`` (a running cost);
- ``progress``: ``r_i = reward_scale * (V_i(t) - V_i(t + dt))`` (potential-based shaping);
- ``global``: every body gets ``-reward_scale * mean_j V_j * dt`` (fully cooperative);
- ``log_progress``: ``r_i = reward_scale * (log(V_i(t) + c) - log(V_i(t + dt) + c))`` with
  ``c = log_progress_c`` (SPEC 6, for learning: ``V`` is quadratic in the errors, so under the two
  modes above the last factor of ten of precision that ``eps_p``/``eps_R`` demand is worth almost
  nothing; the log makes every halving of ``V_i`` worth the same, ``log 2``, down to ``V_i ~ c``);

each ``U`` in ``V_i`` capped at ``u_cap``; then minus ``effort_weight * (|v_i|^2 + |w_i|^2) dt``
and minus ``collision_penalty`` for each body in a collision (``global``: the mean of both over
bodies). A collision terminates the env; ``max_steps`` truncates it.
"""
from __future__ import annotations

import contextlib
import math
import os

import numpy as np
import numba
from numba import njit, prange

from . import LEAF, compile_notice, noticed
from .constraints import ActionModel
from .initial import (ROTATION_TOL, lattice_sites, planar_exact, pose_problem, rotation_problem,
                      sample_rotations, sample_starts, start_always_valid, start_problem)
from .layout import ObservationLayout
from .metrics import (SMALL_BODIES, errors_attitudes, errors_env_small_ws, errors_env_ws,
                      errors_positions, errors_workspace_jit)
from .neighbours import (GRID_MIN_BODIES, all_pairs_structure, search_structure, visit,
                         visit_all_pairs)
from .sensing import graph_share, graph_shares, sense_env_ws, sense_workspace_jit
from .spread_search import _spread_angle_threads
from .so3 import nearest_rotations, se3_step_scalars

REWARD_CODES = {"potential": 0, "progress": 1, "global": 2, "log_progress": 3}
_NO_NOTICE = contextlib.nullcontext()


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
    raise ImportError("envs.core.batch: the few-bodies kernel would skip the grid it must use")
if SMALL_BODIES > 63:  # sensing._sort_hinted holds a body's candidates as bits of an int64
    raise ImportError("envs.core.batch: SMALL_BODIES exceeds the nearby order's 63-bit mask")


#: numpy dtype kinds taken as real numbers in actions (at every entry point) and given poses:
#: float, (unsigned) int, bool
REAL_KINDS = "fiub"


def seeded_rng(seed: int) -> np.random.Generator:
    """The generator of ``gymnasium.utils.seeding.np_random(seed)`` (PCG64 on
    ``SeedSequence(seed)``), without Gymnasium: what ``ParallelEnv.reset(seed=seed)`` draws from."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed)))


def _validated(cfg):
    """``cfg`` if ``build_config`` validated it, else a validated copy of its fields:
    ``Config(...)`` and ``dataclasses.replace`` skip the checks the kernels rely on (a negative
    ``dt``, a graph of other size than ``n_agents`` would be stepped unchecked)."""
    if getattr(cfg, "_raw", None) is not None:  # set by build_config only
        return cfg
    if not callable(getattr(cfg, "replace", None)) or not hasattr(cfg, "n_agents"):
        raise TypeError(f"BatchSim: cfg must be an envs.config.Config (build it with "
                        f"envs.make_config), got {type(cfg).__name__}")
    return cfg.replace()


class BatchSim:
    """State and dynamics of ``num_envs`` copies of one :class:`envs.config.Config`.

    Arrays (``E`` envs, ``n`` bodies): ``p`` (E, n, 3), ``R`` (E, n, 3, 3), ``twist`` (E, n, 6)
    last applied body twists, ``obs`` (E, n, D) float32, ``V`` (E, n) shares, ``clearance``
    (E, n), ``hit`` (E, n) in collision now, ``e_p``/``e_R`` (E,), ``t`` (E,) steps taken,
    ``collisions`` (E,) bodies found in collision so far, ``terminated``/``truncated`` (E,).
    Actions are padded to (E, n, 6): body ``i`` uses its first ``action_model.sizes[i]`` entries.

    ``threads``: how many of numba's threads step the envs (default ``NUMBA_NUM_THREADS``, at
    most that; 1 = the serial kernel); results do not depend on it. ``metrics_every``: compute
    ``e_p``/``e_R`` (SPEC 7) after every ``k``-th step of an env only (they keep their last value
    in between; default 1, every step). The nearby block holds at most ``n - 1`` slots.
    ``force_grid``: the cell-grid neighbour search at any body count (else from
    ``GRID_MIN_BODIES``): the same results but for the last bits of ``V`` and the rewards,
    whose avoidance terms it adds in another order (:mod:`envs.core.sensing`).
    A config not built by :func:`envs.make_config` / ``build_config`` (``Config(...)``,
    ``dataclasses.replace``) is validated first (``ValueError`` names the field). A batch whose
    observations (held twice during a reset) and state would take more than half of this
    machine's memory is refused (``ValueError`` naming ``num_envs``, ``n_agents``, ``n_nearby``
    and ``n_obstacle_slots``).
    """

    def __init__(self, cfg, num_envs: int = 1, force_grid: bool = False, threads=None,
                 metrics_every: int = 1):
        self.cfg = cfg = _validated(cfg)
        self.num_envs = E = _count("num_envs", num_envs, 1)
        self.n = n = cfg.n_agents
        self.threads = thread_count(threads)
        self.metrics_every = _count("metrics_every", metrics_every, 1)
        self.action_model = ActionModel.build(cfg.constraints, cfg.planar, cfg.v_max, cfg.w_max)
        k_near = min(cfg.n_nearby, n - 1)
        self.layout = ObservationLayout(cfg.graph.max_degree, k_near, cfg.n_obstacle_slots)
        _check_memory(E, n, self.layout.size, cfg, k_near)
        self._csr = cfg.graph.csr()
        self._force_grid = bool(force_grid)
        self._small = n <= SMALL_BODIES and not self._force_grid
        self._fc, self._ic = _pack(cfg, self.action_model.basis, self._csr, self._force_grid,
                                   k_near, self.metrics_every)
        # build_config's (a Config made otherwise has none: searched here)
        self._sites = getattr(cfg, "_lattice_sites", None)
        if self._sites is None and cfg.init == "lattice":
            self._sites = lattice_sites(cfg)
        self._start_problem = start_problem(cfg, self._sites)
        #: every start drawn is valid (never retried, a reset of sampled starts never fails)
        self.start_always_valid = self._start_problem is None and start_always_valid(cfg)
        self._no_active = np.zeros(E, dtype=np.bool_)
        self.p = np.zeros((E, n, 3))
        self.R = np.tile(np.eye(3), (E, n, 1, 1))
        self.twist = np.zeros((E, n, 6))
        self.obs = np.zeros((E, n, self.layout.size), dtype=np.float32)
        self.V = np.zeros((E, n))
        self.clearance = np.zeros((E, n))
        self.hit = np.zeros((E, n), dtype=np.bool_)
        self.e_p = np.zeros(E)
        self.e_R = np.zeros(E)
        self.rewards = np.zeros((E, n))
        self.t = np.zeros(E, dtype=np.int64)
        self.collisions = np.zeros(E, dtype=np.int64)
        self.terminated = np.zeros(E, dtype=np.bool_)
        self.truncated = np.zeros(E, dtype=np.bool_)
        # each body's nearby bodies in their order of its last sensing, on the all-pairs
        # search (envs.core.sensing.sense_env_ws); its column 0 the count
        hinted = self._small and k_near >= 1
        self._order = np.zeros((E, n, 1 + k_near) if hinted else (E, 0, 0), np.int64)
        self._never_reset = np.ones(E, dtype=np.bool_)  # step refuses these envs
        self._all_reset = False

    # ------------------------------------------------------------------ reset
    def reset(self, rng=None, env_ids=None, positions=None, rotations=None):
        """Reset the envs ``env_ids`` (default all): sampled, or the given poses.

        ``rng``: one ``np.random.Generator`` drawn from for every reset env in turn, or a
        sequence of generators, one per reset env (how a vector env keeps each env's stream
        apart). :func:`seeded_rng` gives the generator ``ParallelEnv.reset(seed=s)`` uses, so an
        env reset from ``seeded_rng(s)`` starts as that env does. Given ``positions`` (n, 3) /
        ``rotations`` (n, 3, 3) apply to every reset env and are validated first (``ValueError``
        names the body; a rotation within ``ROTATION_TOL`` of SO(3) is replaced by its nearest
        rotation). Given positions alone are checked, and only the rotations are drawn
        (:func:`envs.core.initial.sample_rotations`); given rotations alone, or none, whole starts
        are drawn: every env's draws come first (as :func:`envs.core.initial.sample_poses` makes
        them), then one array pass builds the starts, one compiled call validates them and one
        senses the reset envs (the drawn rotations are then replaced by the given). On a
        ``ValueError`` (a bad pose, or no valid start: :func:`envs.core.initial.sample_starts`'
        1,000 tries, fewer without obstacles where each crowds many bodies) nothing changes, the
        generators' states included.
        """
        ids = np.arange(self.num_envs) if env_ids is None else np.atleast_1d(env_ids)
        if ids.dtype.kind not in "iu" or ids.ndim != 1 or \
                np.any((ids < 0) | (ids >= self.num_envs)) or len(np.unique(ids)) != len(ids):
            raise ValueError(f"reset: env_ids must be distinct integers in [0, {self.num_envs}), "
                             f"got {env_ids!r}")
        fixed_p = _real_array("positions", positions)
        fixed_R = _real_array("rotations", rotations)
        if isinstance(rng, np.random.Generator):
            rngs = [rng] * len(ids)
        elif rng is None:
            if fixed_p is None or fixed_R is None:
                raise ValueError("reset: give rng (a numpy Generator, or one per reset env) to "
                                 "sample the missing positions or rotations")
            rngs = None
        else:
            try:
                rngs = list(rng)
            except TypeError:
                rngs = None
            if rngs is None or len(rngs) != len(ids) or \
                    not all(isinstance(g, np.random.Generator) for g in rngs):
                raise ValueError(f"reset: rng must be a numpy Generator or {len(ids)} of them (one "
                                 f"per reset env), got {rng!r}")
        m = len(ids)
        if fixed_R is not None and fixed_R.shape == (self.n, 3, 3):
            fixed_R = nearest_rotations(fixed_R, ROTATION_TOL)  # to be accepted: made exact
        if fixed_p is not None and fixed_R is not None:
            problem = pose_problem(self.cfg, fixed_p, fixed_R)
            if problem is not None:
                raise ValueError(f"reset options: {problem}")
            P, Rs, sensed = fixed_p, fixed_R, None
        elif fixed_p is not None:
            # given positions: checked first (with rotations that are valid in any variant),
            # then only the rotations are drawn; no random start is drawn, so none can fail
            problem = pose_problem(self.cfg, fixed_p, np.broadcast_to(np.eye(3), (self.n, 3, 3)))
            if problem is not None:
                raise ValueError(f"reset options: {problem}")
            P, Rs, sensed = fixed_p, sample_rotations(self.cfg, rngs), None
        else:
            if fixed_R is not None:  # before any draw, which may take long to fail
                problem = rotation_problem(self.cfg, fixed_R)
                if problem is not None:
                    raise ValueError(f"reset options: {problem}")
            if self._start_problem is not None:
                raise ValueError(f"config: {self._start_problem}")
            sensed = self._state_arrays(m)

            def check(idx, P, R):  # sense the candidates: each one's bodies in collision
                sensed[0][idx] = P
                sensed[1][idx] = R
                active = np.zeros(m, np.bool_)
                active[idx] = True
                self._run(True, active, False, sensed)
                return sensed[6][idx].sum(axis=1)

            # a draw that may fail keeps the generators' states to put back
            fallible = not self.start_always_valid or fixed_R is not None
            saved = [(g, g.bit_generator.state) for g in {id(g): g for g in rngs}.values()] \
                if fallible else ()
            try:
                with self._compiling():
                    P, Rs = sample_starts(self.cfg, rngs, self._sites, check)
                if fixed_R is not None:  # given rotations, drawn positions (valid: sensed)
                    for e in range(m):  # validate every env before writing any
                        problem = pose_problem(self.cfg, P[e], fixed_R)
                        if problem is not None:
                            raise ValueError(f"reset options: {problem}")
                    Rs = fixed_R
                    sensed = None
            except ValueError:
                for g, state in saved:  # no start: nothing drawn either
                    g.bit_generator.state = state
                raise
        self._never_reset[ids] = False
        self._all_reset = not self._never_reset.any()
        self.twist[ids] = 0.0
        self.t[ids] = 0
        self.collisions[ids] = 0
        self.terminated[ids] = False
        self.truncated[ids] = False
        self.rewards[ids] = 0.0
        if sensed is None:
            if self.cfg.planar:  # a given start, planar within PLANAR_TOL: made exactly planar
                P, Rs = planar_exact(P, Rs)
            self.p[ids] = P
            self.R[ids] = Rs
            mask = np.zeros(self.num_envs, dtype=np.bool_)
            mask[ids] = True
            self._run(True, mask, False, self._state_arrays())
        else:  # the check sensed every env's start: copy it in
            for mine, theirs in zip(self._state_arrays(), sensed):
                mine[ids] = theirs
        return self.obs

    def __setstate__(self, state):
        # a batch pickled before the kept nearby order and the never-reset guard: none kept,
        # every env taken as reset (it was stepped or reset when pickled)
        self.__dict__.update(state)
        if "_order" not in state:
            self._order = np.zeros((self.num_envs, 0, 0), np.int64)
        if "_never_reset" not in state:
            self._never_reset = np.zeros(self.num_envs, dtype=np.bool_)
            self._all_reset = True

    def _state_arrays(self, m=None):
        """The arrays a kernel call fills, in its order: this batch's, or fresh ones for ``m``
        envs (where a reset senses its candidates: the state is unchanged until all pass)."""
        if m is None:
            return (self.p, self.R, self.twist, self.obs, self.V, self.clearance, self.hit,
                    self.e_p, self.e_R, self.rewards, self.t, self.collisions, self.terminated,
                    self.truncated, self._order)
        n = self.n
        return (np.zeros((m, n, 3)), np.zeros((m, n, 3, 3)), np.zeros((m, n, 6)),
                np.zeros((m, n, self.layout.size), np.float32), np.zeros((m, n)),
                np.zeros((m, n)), np.zeros((m, n), np.bool_), np.zeros(m), np.zeros(m),
                np.zeros((m, n)), np.zeros(m, np.int64), np.zeros(m, np.int64),
                np.zeros(m, np.bool_), np.zeros(m, np.bool_),
                np.zeros((m,) + self._order.shape[1:], np.int64))

    def _no_actions(self, m):
        if getattr(self, "_zeros", None) is None or len(self._zeros) < m:
            self._zeros = np.zeros((m, self.n, 6))
        return self._zeros[:m]

    # ------------------------------------------------------------------ step
    def step(self, actions: np.ndarray, active=None) -> None:
        """Advance the envs flagged in ``active`` (E,) bool (default: all not done) by one ``dt``.
        A flagged env is stepped even if it is done (a benchmark keeps envs going through
        collisions); the adapters never pass ``active``.

        ``actions`` (E, n, 6) real, padded (every row, stepped or not); values are clipped to
        [-1, 1]. Results land in the state arrays (``obs``, ``rewards``, ``t``, ``collisions``,
        ``terminated``, ...), all updated by one compiled call. A wrong shape or type, or a value
        that is not finite, raises ``ValueError`` (naming the env and body) before any state
        changes.
        """
        auto = active is None
        if not auto:
            active = np.asarray(active)
            if active.shape != (self.num_envs,) or active.dtype != np.bool_:
                # not ints: 7 is no flag (an index array meant as a mask would step others)
                raise ValueError(f"BatchSim.step: active must be a bool array of shape "
                                 f"({self.num_envs},), got {active.dtype} {active.shape}")
            if not (active.flags.writeable and active.flags.c_contiguous):
                active = active.copy()  # as the actions below: not another numba type
        if not self._all_reset:
            due = ~(self.terminated | self.truncated) if auto else active
            never = np.flatnonzero(due & self._never_reset)
            if never.size:
                raise ValueError(f"BatchSim.step: env {never[0]} was never reset (its bodies "
                                 f"would start at the origin); reset it first")
        self._run(False, self._no_active if auto else active, auto, self._state_arrays(),
                  self._checked_actions(actions))

    def _checked_actions(self, actions) -> np.ndarray:
        """``actions`` as the kernel's C-contiguous float64 (E, n, 6) (no copy if it is one),
        checked: the kernel reads the shape it was built for, and a NaN would pass its clip."""
        E, n = self.num_envs, self.n
        a = actions
        # a read-only or unaligned array is another numba type: copied, not compiled for anew
        if not isinstance(a, np.ndarray) or a.dtype != np.float64 or not (
                a.flags.c_contiguous and a.flags.writeable and a.flags.aligned):
            a = np.asarray(a)
            if a.dtype.kind not in REAL_KINDS:
                raise ValueError(f"BatchSim.step: actions must be real numbers of shape "
                                 f"({E}, {n}, 6), got dtype {a.dtype}")
            a = np.array(a, dtype=np.float64, order="C")
        if a.shape != (E, n, 6):
            raise ValueError(f"BatchSim.step: actions must have shape ({E}, {n}, 6) (envs, "
                             f"bodies, padded action), got {a.shape}")
        if _any_not_finite(a.reshape(-1).view(np.int64)):
            e, i = np.argwhere(~np.isfinite(a).all(axis=2))[0]
            raise ValueError(f"BatchSim.step: actions of env {e}, body {i} must be finite, got "
                             f"{a[e, i].tolist()}")
        return a

    @property
    def _split(self) -> bool:
        """Whether this batch's lone env has its bodies split between the threads. Only a
        one-env batch: in a larger one a reset of a single env keeps to the batch's own kernel,
        so training never waits for another kernel to compile."""
        return self.num_envs == 1 and self.threads > 1 and self.n >= SPLIT_MIN_BODIES

    @property
    def _kernels(self):
        """(serial, threads) kernels for this body count (module globals, so a pickled or
        copied BatchSim reuses the compiled ones)."""
        return _SMALL if self._small else _FULL

    def _compiling(self):
        """The first-run notice of this batch's kernel (compile times measured in
        benchmarks/README.md, with a margin for a busy machine), which also starts the compile
        helper (:mod:`envs.core.warm`)."""
        key = (self._small, self.threads > 1 and self.num_envs > 1, self._split)
        if noticed(key):
            return _NO_NOTICE
        from .warm import start

        kind = "small" if self._small else "full"
        return compile_notice(key, seconds=20 if self._small else 30, on_slow=lambda: start(kind))

    def _run(self, sense_only, active, auto, state, actions=None):
        """One kernel call on ``state`` (:meth:`_state_arrays`), serial or over threads."""
        m = len(state[0])
        p, R, *rest = state
        if actions is None:
            actions = self._no_actions(m)
        args = (sense_only, active, auto, p, R, actions, self._fc, self._ic, *rest)
        chunks = min(self.threads, m)
        serial, threaded = self._kernels
        with self._compiling():
            if self._split:
                chunks = self.threads
                threaded = _kernel_bodies
            elif self.threads == 1 or self.num_envs == 1:
                serial(*args)
                return
            # a batch on threads resets single envs with the threaded kernel too (one chunk):
            # one compiled kernel per batch instead of two
            before = numba.get_num_threads()
            numba.set_num_threads(chunks)
            try:
                threaded(chunks, *args)
            finally:
                numba.set_num_threads(before)

    @property
    def synchronized(self) -> np.ndarray:
        """(E,) ``e_p < eps_p and e_R < eps_R`` (SPEC 7)."""
        return (self.e_p < self.cfg.eps_p) & (self.e_R < self.cfg.eps_R)


def _real_array(name, x):
    """A given pose field as a float64 array (``None`` stays ``None``); ``ValueError`` unless
    its entries are real numbers (complex ones would lose their imaginary part)."""
    if x is None:
        return None
    try:
        a = np.asarray(x)
    except ValueError:  # ragged nesting
        raise ValueError(f"reset: {name} must be an array of real numbers, got {x!r}") from None
    if a.dtype.kind == "O":  # Python numbers in an object array: real ones convert
        try:
            a = np.array(a, dtype=float)
        except (TypeError, ValueError):
            pass
    if a.dtype.kind not in REAL_KINDS:
        raise ValueError(f"reset: {name} must be real numbers, got dtype {a.dtype}")
    return np.array(a, dtype=float)


@njit(cache=True, nogil=True)
def _any_not_finite(bits):
    """Whether any of the float64 values whose bits are ``bits`` (int64) is NaN or inf: its
    exponent field all ones. An integer max vectorizes; ``np.isfinite(a).all()`` took 4.5x as
    long at 1,024 x 10 x 6 (15 vs 3.4 us), and a dot product, BLAS threads beside numba's, made
    the step 2.3x slower."""
    top = np.int64(0)
    for q in range(bits.shape[0]):
        top = max(top, bits[q] & 0x7FF0000000000000)
    return top == 0x7FF0000000000000


#: bytes of state a body holds beside its observation: poses, twists, shares, flags, step
#: scratch (measured: 100,000 crowd bodies peak at 410 MB with 98-float observations)
_BODY_BYTES = 2_000


def _check_memory(E, n, D, cfg, k_near):
    """``ValueError`` naming the fields if ``E`` envs of ``n`` bodies with ``D``-float
    observations (a reset holds them twice) would take more than half of this machine's memory:
    each field is bounded, their product is not, and an allocation the system grants lazily
    ends in the process being killed when it is touched, not in a MemoryError."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):  # no sysconf (Windows): no check
        return
    need = E * n * (2 * 4 * D + _BODY_BYTES)
    if need > total // 2:
        raise ValueError(
            f"BatchSim: {E} env(s) x {n} bodies (n_agents) with {D} observation floats each "
            f"(graph degree {cfg.graph.max_degree}, n_nearby {k_near}, n_obstacle_slots "
            f"{cfg.n_obstacle_slots}) would take about {need / 1e9:,.1f} GB, more than half of "
            f"this machine's {total / 1e9:,.1f} GB; lower num_envs, n_agents, n_nearby or "
            "n_obstacle_slots")


def thread_count(threads, where="BatchSim"):
    """``threads`` as an int in ``[1, NUMBA_NUM_THREADS]`` (``None``: ``NUMBA_NUM_THREADS``);
    a ``ValueError`` that starts with ``where`` otherwise."""
    limit = numba.config.NUMBA_NUM_THREADS
    return limit if threads is None else _count("threads", threads, 1, limit, where)


def _count(name, x, lo, hi=None, where="BatchSim"):
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, np.integer)) or x < lo or \
            (hi is not None and x > hi):
        span = f"in [{lo}, {hi}]" if hi is not None else f">= {lo}"
        raise ValueError(f"{where}: {name} must be an integer {span}, got {x!r}")
    return int(x)
