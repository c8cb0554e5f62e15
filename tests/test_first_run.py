"""First run as a new user sees it (issue 7 items 2, 3): a compile notice on stderr, and numba's
cache outside the source tree, also from a read-only install."""
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

import envs.core
from envs.core import compile_notice

ROOT = Path(__file__).resolve().parents[1]


def test_a_slow_first_call_is_announced_once_on_stderr(capfd):
    with compile_notice("test-slow", delay=0.05):
        time.sleep(0.4)
    err = capfd.readouterr().err
    assert err.count("compiling the simulation kernels") == 1 and "first run only" in err
    assert str(envs.core.CACHE_DIR) in err
    with compile_notice("test-slow", delay=0.05):  # the same key again: silent
        time.sleep(0.2)
    with compile_notice("test-fast", delay=0.5):  # a cache load is fast: silent
        pass
    time.sleep(0.6)
    assert capfd.readouterr().err == ""


def test_the_cache_follows_numba_cache_dir():
    # numba reads an empty NUMBA_CACHE_DIR as unset
    assert envs.core.CACHE_DIR == (os.environ.get("NUMBA_CACHE_DIR") or envs.core.CACHE_DIR)
    assert not str(envs.core.CACHE_DIR).startswith(str(ROOT / "envs"))


_TWO_COPIES = """
import sys
sys.path.insert(0, sys.argv[1])
import core_copy.potentials  # a second copy of the core first, as benchmarks/core_ab.py does
import envs.core
from envs.core.potentials import avoidance_1
from baselines.safety import displacement_row
def served_by(f):
    return getattr(type(f._cache._impl.locator), "_rigid_body_sync", None)
print(envs.core.CACHE_DIR is not None, served_by(core_copy.potentials.avoidance_1))
print(served_by(avoidance_1), served_by(displacement_row), envs.core.__file__)
"""


@pytest.mark.parametrize("through_a_link", [False, True])
def test_each_copy_of_the_core_has_its_own_cache_locator(tmp_path, through_a_link):
    """A copy of the core imported before this one (core_ab.py's other revision) leaves this
    one's kernels, and the safety filter's, stamped with this core's digest: not with numba's
    per-file stamps, which kept a stale step after an edit of sensing.py alone. So does a
    checkout imported through a symbolic link."""
    shutil.copytree(ROOT / "envs" / "core", tmp_path / "core_copy",
                    ignore=shutil.ignore_patterns("__pycache__"))
    cwd, env = ROOT, None
    if through_a_link:  # imported as <link>/envs/core/...: the cwd would be resolved
        (tmp_path / "link").symlink_to(ROOT, target_is_directory=True)
        cwd, env = tmp_path, dict(os.environ, PYTHONPATH=str(tmp_path / "link"))
    out = subprocess.run([sys.executable, "-c", _TWO_COPIES, str(tmp_path)], capture_output=True,
                         text=True, cwd=cwd, env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    first, second = out.stdout.splitlines()[-2:]
    assert first == f"True {tmp_path / 'core_copy'}"
    core = ROOT / "envs" / "core"
    imported = (tmp_path / "link" if through_a_link else ROOT) / "envs" / "core" / "__init__.py"
    assert second == f"{core} {core} {imported}"


# Root writes anywhere, whatever the modes: the probe also refuses, as the OS would for any other
# user, every write under the paths in RBS_READ_ONLY (numba writes through open, os.makedirs and
# tempfile.TemporaryFile).
_PROBE = """
import builtins, os, tempfile
RO = [os.path.abspath(p) for p in os.environ["RBS_READ_ONLY"].split(os.pathsep)]
def guard(path):
    if any(os.path.abspath(os.fspath(path)).startswith(p) for p in RO):
        raise PermissionError(13, "Permission denied (read-only)", os.fspath(path))
_open, _makedirs, _tf = builtins.open, os.makedirs, tempfile.TemporaryFile
def open_(file, mode="r", *a, **k):
    if isinstance(file, (str, bytes, os.PathLike)) and any(c in mode for c in "wax+"):
        guard(file)
    return _open(file, mode, *a, **k)
def makedirs(name, *a, **k):
    if not os.path.isdir(name):
        guard(name)
    return _makedirs(name, *a, **k)
def temporary_file(*a, dir=None, **k):
    if dir is not None:
        guard(dir)
    return _tf(*a, dir=dir, **k)
builtins.open, os.makedirs, tempfile.TemporaryFile = open_, makedirs, temporary_file
import numpy as np, envs.core
from envs.core.potentials import avoidance, avoidance_1
print(avoidance(np.array([0.3]), 0.2, 0.6)[0], avoidance_1(0.09, 0.04, 0.36))
print(envs.core.CACHE_DIR)
"""


def _nbi(path):
    return sorted(str(p) for p in Path(path).rglob("*.nbi"))


@pytest.mark.parametrize("cache_home_writable", [True, False])
def test_a_read_only_install_caches_in_the_user_cache_dir(tmp_path, cache_home_writable):
    """A copy of the package that cannot be written (a root-owned site-packages, an image)
    imports and compiles, caching under $XDG_CACHE_HOME, or in the temp dir when that is not
    writable either; nothing is written into the package."""
    install = tmp_path / "site"
    shutil.copytree(ROOT / "envs", install / "envs",
                    ignore=shutil.ignore_patterns("__pycache__"))
    home = tmp_path / "cache"
    home.mkdir()
    (tmp_path / "tmp").mkdir()
    read_only = [install] + ([] if cache_home_writable else [home])
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(PYTHONPATH=str(install), XDG_CACHE_HOME=str(home), PYTHONDONTWRITEBYTECODE="1",
               TMPDIR=str(tmp_path / "tmp"), RBS_READ_ONLY=os.pathsep.join(map(str, read_only)))
    out = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True,
                         env=env, cwd=tmp_path, timeout=300)
    assert out.returncode == 0, out.stderr
    cache_dir = out.stdout.split()[-1]
    expected = home if cache_home_writable else tmp_path / "tmp"
    assert cache_dir.startswith(str(expected)), cache_dir
    assert _nbi(cache_dir) and not _nbi(install)


_SIGNATURES = """
import importlib, pkgutil, sys
import numba
import numpy as np
import envs.core
from envs.core import warm
from envs.core.batch import BatchSim
from envs.scenarios import make_config
from numba.core.registry import CPUDispatcher

for kind, n in (("small", 10), ("full", 60)):
    for call in warm.leaves(kind):  # what the helper process compiles
        call()
    sim = BatchSim(make_config("crowd", n_agents=n), 2, threads=1)
    assert sim._small == (kind == "small")
    sim.reset([np.random.default_rng(0), np.random.default_rng(1)])
    sim.step(np.zeros((2, n, 6)))
if numba.config.NUMBA_NUM_THREADS > 1:  # a lone large env, its bodies split between threads
    sim = BatchSim(make_config("crowd", n_agents=300), 1, threads=2)
    sim.reset([np.random.default_rng(0)])
    sim.step(np.zeros((1, 300, 6)))
for info in pkgutil.iter_modules(envs.core.__path__):
    mod = importlib.import_module("envs.core." + info.name)
    for name, f in vars(mod).items():
        if isinstance(f, CPUDispatcher) and len(f.signatures) > 1:
            print(info.name, name, *f.signatures, sep="\\n  ")
"""


@pytest.mark.cold_compile
def test_the_compile_helper_compiles_what_the_kernels_call(tmp_path):
    """The helper's calls (envs.core.warm) use the kernels' argument types, so the kernels load
    them instead of compiling them, and no core function is compiled twice (e.g. once more for a
    literal 0): after the helper's calls and a cold reset and step of both kernels, every core
    function holds one signature."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path), RIGID_BODY_SYNC_COMPILE_HELPER="0",
               PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", _SIGNATURES], capture_output=True, text=True,
                         env=env, cwd=tmp_path, timeout=600)
    assert out.returncode == 0, out.stderr
    assert out.stdout == "", "compiled more than once:\n" + out.stdout


def test_the_compile_helper_runs_and_is_skipped_when_asked(monkeypatch):
    from envs.core import warm

    assert subprocess.run([sys.executable, "-m", "envs.core.warm", "nope"], cwd=ROOT,
                          capture_output=True).returncode == 2
    with pytest.raises(ValueError, match="kind must be one of"):
        warm.start("nope")
    monkeypatch.setenv("RIGID_BODY_SYNC_COMPILE_HELPER", "0")
    monkeypatch.setattr(warm, "_started", set())
    assert warm.start("small") is None
    monkeypatch.setenv("RIGID_BODY_SYNC_COMPILE_HELPER", "1")
    proc = warm.start("small")
    if warm._cores() >= 2:
        assert proc.wait(timeout=300) == 0
        assert warm.start("small") is None  # once per process


@pytest.mark.cold_compile
def test_the_safety_filters_cold_compile_is_announced(tmp_path):
    """Its kernel compiles on the first filtered step (~5 s cold, silent before)."""
    code = """
import baselines
from baselines.safety import SafetyFilter
from envs import rigid_body_sync_v0
env = rigid_body_sync_v0.parallel_env("formation_obstacles")
pol = SafetyFilter(env, baselines.make("avoidance", env))
obs, infos = env.reset(seed=0)
pol.act(obs, infos)
"""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))  # cold: nothing cached
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                          cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.count("compiling the safety filter's kernel with numba") == 1
