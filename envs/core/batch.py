"""``BatchSim``: the whole simulation on a batch of envs x bodies, no Gymnasium or PettingZoo.

One compiled call per step (:mod:`envs.core.step_kernel`) decodes the padded actions into body
twists (SPEC 4), integrates them exactly on SE(3) (SPEC 2), senses (layout.py), scores ``V_i``
(SPEC 6), measures the errors (SPEC 7), computes rewards and updates the step counts and episode
flags, for every env; the same kernel, told ``sense_only``, senses the envs of a reset. With
``threads > 1`` its ``prange`` version steps contiguous runs of envs on numba's threads, each env
by the same code on its own data (bit-identical to one thread). This module holds the state, its
validation and the reset. Rewards (``reward_mode``):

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
import os
import warnings

import numpy as np
import numba
from numba import njit

from . import compile_notice, noticed
from .constraints import ActionModel
from .initial import (ROTATION_TOL, lattice_sites, planar_exact, pose_problem, rotation_problem,
                      sample_rotations, sample_starts, start_always_valid, start_problem)
from .layout import ObservationLayout
from .so3 import nearest_rotations
from .step_kernel import _FULL, _SMALL, SMALL_BODIES, SPLIT_MIN_BODIES, _kernel_bodies, _pack

_NO_NOTICE = contextlib.nullcontext()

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
            if _fork.unsafe:  # the same results, on one thread (see _ForkGuard)
                _fork.warn()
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


class _ForkGuard:
    """Whether numba's threads can run in this process. GNU OpenMP (numba's ``omp`` layer, the
    one found here when TBB is not installed) cannot run in a child forked after the parent
    started it: the child aborts ("fork() called from a process already using GNU OpenMP") and
    a ``multiprocessing`` pool waits for it forever. Such a child steps on one thread instead;
    results do not depend on the thread count, so only its speed differs. (An ``omp`` layer
    started but never run also counts: a false alarm costs only speed.)"""

    def __init__(self):
        self.unsafe = False  # forked after the omp layer started, here or in an ancestor
        self._warned = False
        if hasattr(os, "register_at_fork"):
            os.register_at_fork(after_in_child=self._forked)

    def _forked(self):
        try:
            self.unsafe = self.unsafe or numba.threading_layer() == "omp"
        except ValueError:  # no layer started yet: the child may start its own
            pass
        self._warned = False

    def warn(self):
        if not self._warned:
            self._warned = True
            warnings.warn("BatchSim: this process was forked after its parent started numba's "
                          "OpenMP threads, which cannot run in it; stepping on one thread (the "
                          "same results). The 'spawn' or 'forkserver' start method keeps the "
                          "threads", RuntimeWarning, stacklevel=2)


_fork = _ForkGuard()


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
