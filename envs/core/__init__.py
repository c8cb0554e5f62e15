"""Array core: batched state and compiled kernels; imports neither Gymnasium nor PettingZoo.

Numba's on-disk cache (``cache=True``) stamps a kernel with its own file only, so editing a
function that a kernel calls from another file (``so3.py`` for the step) would leave the stale
compiled step in use. The locators below, which serve only this package's files (and the folders
named with :func:`serve_with_core`), add a digest of every source here to the stamp, so any edit
of the core recompiles what depends on it; numba's handling of every other package is left as it
was.

They also keep the cache out of the source tree (a read-only install, a container image): it
goes to ``NUMBA_CACHE_DIR`` when set, else to the user's cache directory
(``$XDG_CACHE_HOME/rigid-body-sync/numba``, by default ``~/.cache/...``; numba's ``appdirs``
picks the platform's), else, when neither is writable, to a per-user folder of the temp dir.
:data:`CACHE_DIR` is where it goes.
"""
import hashlib
import os
import pathlib
import sys
import tempfile
import threading
from contextlib import contextmanager

_HERE = pathlib.Path(__file__).resolve().parent
_APP = "rigid-body-sync"
#: folders whose numba-cached kernels the locator below serves: this one, and those named with
#: :func:`serve_with_core`
_SERVED = {str(_HERE)}
#: numba's cache folder for this package's kernels (see the module docstring)
CACHE_DIR = None


def _sources_digest() -> str:
    digest = hashlib.sha1()
    for src in sorted(_HERE.glob("*.py")):
        digest.update(src.name.encode())
        digest.update(src.read_bytes())
    return digest.hexdigest()


def _writable(path: str) -> bool:
    try:
        os.makedirs(path, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()
        return True
    except OSError:
        return False


def _cache_root() -> str:
    from numba import config
    from numba.misc.appdirs import AppDirs

    if config.CACHE_DIR:
        return config.CACHE_DIR
    user = os.path.join(AppDirs(appname=_APP, appauthor=False).user_cache_dir, "numba")
    if _writable(user):
        return user
    uid = os.getuid() if hasattr(os, "getuid") else os.getpid()
    return os.path.join(tempfile.gettempdir(), f"{_APP}-{uid}", "numba")


def _install_cache_locators() -> None:
    global CACHE_DIR
    from numba.core import caching

    impl = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl", None)
    base = getattr(caching, "UserProvidedCacheLocator", None) or \
        getattr(caching, "_UserProvidedCacheLocator", None)
    if impl is None or base is None:
        return  # numba moved its internals: numba's own locators and per-file stamps only
    here = str(_HERE)
    # one locator per copy of this package: a second copy (benchmarks/core_ab.py imports another
    # revision's core beside this one) gets its own, not the first's, which serves only the
    # first's files and would leave the second's to numba's per-file stamps (stale kernels
    # after an edit in another file, measured as no change)
    if any(getattr(c, "_rigid_body_sync", None) == here for c in impl._locator_classes):
        return
    digest = _sources_digest()
    CACHE_DIR = root = _cache_root()

    class CoreCacheLocator(base):
        """Numba's user-provided-directory locator, pointed at :data:`CACHE_DIR`."""

        _rigid_body_sync = here

        def __init__(self, py_func, py_file):
            super().__init__(py_func, py_file)
            self._cache_path = os.path.join(root, self.get_suitable_cache_subpath(py_file))

        def get_source_stamp(self):
            return (base.get_source_stamp(self), digest)

        @classmethod
        def from_function(cls, py_func, py_file):
            if os.path.dirname(os.path.realpath(py_file)) not in _SERVED:
                return None
            # base.from_function returns None unless NUMBA_CACHE_DIR is set: skip that test
            self = cls(py_func, py_file)
            try:
                self.ensure_cache_path()
            except OSError:
                return None
            return self

    impl._locator_classes.insert(0, CoreCacheLocator)


_install_cache_locators()


def serve_with_core(file: str) -> None:
    """Cache the kernels of ``file``'s folder as this package's are (in :data:`CACHE_DIR`,
    stamped with the digest of the core's sources too), for kernels that call core functions from
    their own file (``baselines/safety.py`` calls ``so3.exp_coefficients``): an edit of the core
    then recompiles them. Call it before they are defined."""
    _SERVED.add(os.path.dirname(os.path.realpath(file)))


def _leaf_options() -> dict:
    from numba.core.cpu import CPUTargetOptions

    opts = {"cache": True, "nogil": True}
    if hasattr(CPUTargetOptions, "_nrt"):
        opts["_nrt"] = False
    return opts


#: ``njit`` options of the leaf helpers that a step calls once per body or per pair. Numba counts
#: the references to every array a compiled function receives: two atomic operations per array
#: argument per call, unless LLVM inlines the call and prunes them. Profiled (perf, then gdb on
#: the two refcount helpers), they were ~60% of a 10-body step: ~1,000 per env-step. These helpers
#: neither allocate nor keep an array (they read and write their callers' buffers), so they are
#: compiled without the runtime's reference counting: numba's ``_nrt`` option (private, but a
#: target option since numba 0.54; without it, numba's default and the same results). Rules: a
#: LEAF function returns no array and calls only LEAF or inline="always" functions (a plain
#: ``njit`` function first compiled from one inherits the option, and that copy would then serve
#: callers that count references); tests/test_batch.py checks both.
LEAF = _leaf_options()

# a cold compile of the step on the 2-core project machine (benchmarks/README.md)
_COMPILE_SECONDS = 25
_noticed = set()
_notice_lock = threading.Lock()


def noticed(key) -> bool:
    """Whether a :func:`compile_notice` body has run under ``key`` in this process (callers then
    skip the context manager: ~5 us a call, a seventh of a one-env ParallelEnv step)."""
    return key in _noticed


@contextmanager
def compile_notice(key, delay: float = 0.5, seconds: int = _COMPILE_SECONDS, on_slow=None,
                   what: str = "the simulation kernels"):
    """Run the body; if this is the first body run under ``key`` in the process and it takes
    longer than ``delay`` seconds (numba compiling ``what``, not loading its cache), say so on
    stderr, with ``seconds`` as the expected compile time, and call ``on_slow()`` (from a timer
    thread)."""
    with _notice_lock:
        first = key not in _noticed
        _noticed.add(key)
    if not first:
        yield
        return

    def say():
        print(f"{_APP}: compiling {what} with numba (first run only, up to "
              f"about {seconds} s on a quiet machine; cached in {CACHE_DIR})", file=sys.stderr,
              flush=True)
        if on_slow is not None:
            on_slow()

    timer = threading.Timer(delay, say)
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()
