"""The random numbers of many envs' starts in one compiled call, numpy's own bit for bit.

No SPEC formula lives here: the start distribution is this project's (``envs.core.initial``; a
start's validity is SPEC 4's, checked there).

Env ``e``'s generator is called in this order: the lattice start takes its sites by
``choice(n_sites, n, replace=False)``, then jitter ``uniform(-1, 1, (n, 3))``; the ring start a
phase ``uniform(0, 2 pi)``, then angle, radius and (3D) height jitter, ``uniform(-j, j, n)``
each; then the attitudes: 3D, axes ``normal(size=(n, 3))`` and angles ``uniform(0, a, n)``;
planar, yaws ``uniform(-a, a, n)``. An env's start and its generator's state afterwards are
what those numpy calls give (:func:`_numpy_draws` makes them; a test checks the kernel against
them).

Why not numpy's calls for every env: they cost ~16 us an env with the Python around them. Here
one compiled call draws every env's numbers with numpy's algorithms on each generator's own
bit generator state: numba's ``Generator.normal`` for the normal draws, the integer and uniform
draws written out (numba's ``Generator.integers`` costs ~1 s of compile). numba takes a
``Generator`` argument for ~7 us, so each generator reaches the kernel as the address of its C
``bitgen_t`` (numpy's documented ``BitGenerator.capsule``), ~0.4 us. A single env is drawn by
numpy's calls themselves (:data:`COMPILED_MIN_ENVS`).
"""
from __future__ import annotations

import ctypes
import math

import numpy as np
from llvmlite import ir
from numba import config, njit, types
from numba.core import cgutils
from numba.extending import intrinsic

_BITGEN = types.NumPyRandomBitGeneratorType("bit_generator")
_capsule_pointer = ctypes.pythonapi.PyCapsule_GetPointer
_capsule_pointer.restype = ctypes.c_void_p
_capsule_pointer.argtypes = [ctypes.py_object, ctypes.c_char_p]


def bitgen_addresses(rngs) -> np.ndarray:
    """(m,) uint64: the ``bitgen_t *`` of each generator's bit generator (it stays valid while the
    generator lives)."""
    return np.array([_capsule_pointer(g.bit_generator.capsule, b"BitGenerator") for g in rngs],
                    dtype=np.uint64)


def _slot(k):
    """LLVM IR: ``(state, function k)`` of the ``bitgen_t`` at an address: ``{void *state;
    next_uint64, next_uint32, next_double}`` (numpy/random/bitgen.h)."""
    def load(builder, address):
        base = builder.inttoptr(address, ir.IntType(64).as_pointer())
        return (builder.load(base),
                builder.load(builder.gep(base, [ir.Constant(ir.IntType(32), k)])))
    return load


def _next(k, ret):
    """A compiled ``next_*(address)`` calling the bit generator's function ``k``."""
    @intrinsic
    def call(typingctx, address):
        def codegen(context, builder, sig, args):
            state, fn = _slot(k)(builder, args[0])
            fnty = ir.FunctionType(context.get_value_type(ret), [ir.IntType(64)])
            return builder.call(builder.inttoptr(fn, fnty.as_pointer()), [state])
        return ret(types.uint64), codegen
    return call


_next_uint32 = _next(2, types.uint32)
_next_double = _next(3, types.float64)


@intrinsic
def _generator(typingctx, address):
    """The ``np.random.Generator`` (numba's model) drawing from the ``bitgen_t`` at ``address``,
    for numba's ``normal`` (numpy's ziggurat, whose tables numba carries)."""
    def codegen(context, builder, sig, args):
        bitgen = cgutils.create_struct_proxy(_BITGEN)(context, builder)  # zero-filled: no parent
        bitgen.state, bitgen.fnptr_next_uint64 = _slot(1)(builder, args[0])
        bitgen.state_address = bitgen.state
        bitgen.fnptr_next_uint32 = _slot(2)(builder, args[0])[1]
        bitgen.fnptr_next_double = _slot(3)(builder, args[0])[1]
        bitgen.bit_generator = args[0]
        gen = cgutils.create_struct_proxy(types.npy_rng)(context, builder)  # null meminfo, parent
        gen.bit_generator = bitgen._getvalue()
        return gen._getvalue()

    return types.npy_rng(types.uint64), codegen


@njit(cache=True, nogil=True)
def _bounded(address, rng):
    """numpy's ``random_bounded_uint64(bitgen, 0, rng, 0, 0)`` for ``rng < 2**32 - 1``: an
    integer in ``[0, rng]`` by Lemire's method on 32-bit draws (no draw when ``rng == 0``).
    Written out since numba's ``Generator.integers`` compiles its every dtype branch (~1 s)."""
    if rng == 0:
        return 0
    excl = np.uint64(rng) + np.uint64(1)
    low = np.uint64(0xFFFFFFFF)
    m = np.uint64(_next_uint32(address)) * excl
    if (m & low) < excl:
        threshold = (low - np.uint64(rng)) % excl
        while (m & low) < threshold:
            m = np.uint64(_next_uint32(address)) * excl
    return np.int64(m >> np.uint64(32))


@njit(cache=True, nogil=True)
def _uniform(address, low, span):
    """numpy's ``random_uniform``: ``low + span * next_double``."""
    return low + span * _next_double(address)


@njit(cache=True, nogil=True)
def _choice(address, pop, out, arange):
    """``out[:] = g.choice(pop, size=len(out), replace=False)``, as numpy 1.17-2.x computes it:
    a tail shuffle of ``arange`` (``pop`` entries) for a large share of a large population, else
    Floyd's algorithm on a hash set, then a shuffle."""
    size = out.shape[0]
    if pop > 10000 and size > pop // 50:
        for i in range(pop):
            arange[i] = i
        for i in range(pop - 1, max(pop - size, 1) - 1, -1):
            j = _bounded(address, i)
            t = arange[j]
            arange[j] = arange[i]
            arange[i] = t
        for i in range(size):
            out[i] = arange[pop - size + i]
        return
    empty = np.uint64(0xFFFFFFFFFFFFFFFF)
    one = np.uint64(1)
    mask = np.uint64(1.2 * size)  # the smallest 2^k - 1 >= 1.2 size
    for s in (1, 2, 4, 8, 16, 32):
        mask |= mask >> np.uint64(s)
    table = np.full(mask + one, empty)
    for j in range(pop - size, pop):
        val = np.uint64(_bounded(address, j))
        loc = val & mask
        while table[loc] != empty and table[loc] != val:
            loc = (loc + one) & mask
        if table[loc] == empty:
            table[loc] = val
            out[j - pop + size] = np.int64(val)
        else:  # val was drawn before: take j instead
            loc = np.uint64(j) & mask
            while table[loc] != empty:
                loc = (loc + one) & mask
            table[loc] = np.uint64(j)
            out[j - pop + size] = j
    for i in range(size - 1, 0, -1):
        j = _bounded(address, i)
        t = out[j]
        out[j] = out[i]
        out[i] = t


@njit(cache=True, nogil=True)
def _draw_kernel(bitgens, lattice, planar, pop, jitter, attitude, sites, unit, phase, ring, axis,
                 angle):
    """Env ``e``'s numbers from the generator at ``bitgens[e]``, in the order of the module
    docstring; outputs of the other start kind are left alone."""
    n = angle.shape[1]
    arange = np.empty(pop if lattice else 0, np.int64)
    for e in range(bitgens.shape[0]):
        a = bitgens[e]
        # numpy's uniform(low, high) is low + (high - low) * next_double
        if lattice:
            _choice(a, pop, sites[e], arange)
            for i in range(n):
                for k in range(3):
                    unit[e, i, k] = _uniform(a, -1.0, 2.0)
        else:
            phase[e] = _uniform(a, 0.0, 2.0 * math.pi)
            for k in range(2 if planar else 3):
                for i in range(n):
                    ring[e, k, i] = _uniform(a, -jitter, jitter - (-jitter))
        if planar:
            for i in range(n):
                angle[e, i] = _uniform(a, -attitude, attitude - (-attitude))
        else:
            g = _generator(a)
            for i in range(n):
                for k in range(3):
                    axis[e, i, k] = g.normal(0.0, 1.0)
            for i in range(n):
                angle[e, i] = _uniform(a, 0.0, attitude)


#: fewer envs than this are drawn by numpy's own calls (:func:`_numpy_draws`, the same numbers):
#: as fast for one env, and a process that only ever resets one env at a time (a ParallelEnv)
#: never compiles :func:`_draw_kernel` (~1.5 s on a first run)
COMPILED_MIN_ENVS = 2


def _numpy_draws(cfg, rng, pop, e, chosen, unit, phase, ring, axis, angle):
    """Env ``e``'s numbers by numpy's Generator methods, in the order of the module docstring
    (the reference the kernel is tested against)."""
    n = cfg.n_agents
    if cfg.init == "lattice":
        chosen[e] = rng.choice(pop, size=n, replace=False)
        unit[e] = rng.uniform(-1.0, 1.0, size=(n, 3))
    else:
        j = cfg.init_jitter
        phase[e] = rng.uniform(0.0, 2.0 * math.pi)
        for k in range(2 if cfg.planar else 3):
            ring[e, k] = rng.uniform(-j, j, n)
    if cfg.planar:
        angle[e] = rng.uniform(-cfg.init_attitude, cfg.init_attitude, n)
    else:
        axis[e] = rng.normal(size=(n, 3))
        angle[e] = rng.uniform(0.0, cfg.init_attitude, n)


def draw_starts(cfg, rngs, sites):
    """Every env's numbers for one try of its start, env ``e`` from ``rngs[e]`` (a generator may
    appear several times: it is then drawn from env after env); ``sites``: the lattice's sites
    (:func:`~envs.core.initial.lattice_sites`), or ``None``. Returns ``(chosen (m, n) indices
    into ``sites``, unit (m, n, 3) jitter in [-1, 1], phase (m,), ring
    (m, 3, n) angle/radius/height jitter, axis (m, n, 3) unnormalized, angle (m, n))``; the arrays
    of the other start kind and, planar, ``axis`` and the ring's height are unused."""
    m = len(rngs)
    n = cfg.n_agents
    lattice = cfg.init == "lattice"
    if lattice and not n <= len(sites) < 0xFFFFFFFF:  # _choice's range, _bounded's 32 bits
        raise ValueError(f"draw_starts: {len(sites)} lattice sites for {n} bodies, expected "
                         f"between n_agents and 2**32 - 2")
    out = (np.zeros((m, n), np.int64), np.zeros((m, n, 3)), np.zeros(m), np.zeros((m, 3, n)),
           np.zeros((m, n, 3)), np.zeros((m, n)))
    if m < COMPILED_MIN_ENVS or config.DISABLE_JIT:  # (intrinsics have no plain-Python form)
        for e, rng in enumerate(rngs):
            _numpy_draws(cfg, rng, len(sites) if lattice else 0, e, *out)
        return out
    addresses = bitgen_addresses(rngs)
    locks = list({id(g.bit_generator.lock): g.bit_generator.lock for g in rngs}.values())
    taken = 0
    try:  # numpy's own draws hold each bit generator's lock too
        for lock in locks:
            lock.acquire()
            taken += 1
        _draw_kernel(addresses, lattice, bool(cfg.planar), len(sites) if lattice else 0,
                     float(cfg.init_jitter), float(cfg.init_attitude), *out)
    finally:
        for lock in locks[:taken]:
            lock.release()
    return out
