"""Array core: batched state and compiled kernels; imports neither Gymnasium nor PettingZoo.

Numba's on-disk cache (``cache=True``) only notices edits to a kernel's own file, not to the
kernels it calls from other files, so a stale cached step could survive an edit of ``so3.py``.
Keying the cache folder by a hash of this package's sources makes any edit start a fresh cache.
An explicit ``NUMBA_CACHE_DIR`` is respected.
"""
import hashlib
import os
import pathlib
import shutil


def _cache_dir() -> str:
    here = pathlib.Path(__file__).resolve().parent
    digest = hashlib.sha1()
    for src in sorted(here.glob("*.py")):
        digest.update(src.name.encode())
        digest.update(src.read_bytes())
    key = f"numba-{digest.hexdigest()[:16]}"
    local = here / "__pycache__"
    if os.access(here, os.W_OK) and (not local.exists() or os.access(local, os.W_OK)):
        parent = local
    else:
        parent = pathlib.Path.home() / ".cache" / "rigid_body_sync"
    for old in parent.glob("numba-*"):  # caches of earlier sources can never be used again
        if old.name != key:
            shutil.rmtree(old, ignore_errors=True)
    return str(parent / key)


if not os.environ.get("NUMBA_CACHE_DIR"):
    import numba

    numba.config.CACHE_DIR = _cache_dir()
