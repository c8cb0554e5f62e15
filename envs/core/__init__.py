"""Array core: batched state and compiled kernels; imports neither Gymnasium nor PettingZoo.

Numba's on-disk cache (``cache=True``) stamps a kernel with its own file only, so editing a
function that a kernel calls from another file (``so3.py`` for the step) would leave the stale
compiled step in use. The locators below, which serve only this package's files, add a digest of
every source here to the stamp: any edit of the core recompiles what depends on it, in numba's
usual cache folders, and numba's handling of every other package is left as it was.
"""
import hashlib
import os
import pathlib

_HERE = pathlib.Path(__file__).resolve().parent


def _sources_digest() -> str:
    digest = hashlib.sha1()
    for src in sorted(_HERE.glob("*.py")):
        digest.update(src.name.encode())
        digest.update(src.read_bytes())
    return digest.hexdigest()


def _install_cache_locators() -> None:
    from numba.core import caching

    impl = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl", None)
    names = ("UserProvidedCacheLocator", "InTreeCacheLocator", "UserWideCacheLocator")
    bases = [getattr(caching, n, None) or getattr(caching, "_" + n, None) for n in names]
    if impl is None or None in bases:
        return  # numba moved its internals: per-file stamps only (clear __pycache__ by hand)
    if any(getattr(c, "_rigid_body_sync", False) for c in impl._locator_classes):
        return
    digest = _sources_digest()
    here = str(_HERE)

    def scoped(base):
        class Locator(base):
            _rigid_body_sync = True

            def get_source_stamp(self):
                return (base.get_source_stamp(self), digest)

            @classmethod
            def from_function(cls, py_func, py_file):
                if os.path.dirname(os.path.abspath(py_file)) != here:
                    return None
                return super().from_function(py_func, py_file)

        Locator.__name__ = Locator.__qualname__ = f"Core{base.__name__.lstrip('_')}"
        return Locator

    impl._locator_classes[:0] = [scoped(b) for b in bases]


_install_cache_locators()
