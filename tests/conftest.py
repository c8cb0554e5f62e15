"""Marks the test files whose outcome cannot depend on Gymnasium's version (``gym_free``).

.ci/run runs the suite a second time in the rllib venv, whose Ray pins an older Gymnasium; the
files marked here are skipped there when numpy, scipy and numba are the same versions in both
venvs (numpy, scipy, numba and llvmlite). A file is ``gym_free`` when every import in it, at
module level or inside a test, is of the standard library (less ``subprocess``, ``importlib``,
``runpy`` and ``multiprocessing``, which could run or load anything), numpy, scipy, numba,
pytest, or the array core and config (``envs.core``, ``envs.config``, ``envs.scenarios``,
``envs.graph`` and the names ``envs`` itself exports besides the adapter), none of which imports
Gymnasium or PettingZoo (tests/test_layering.py); and when it calls no ``exec``, ``eval``,
``compile``, ``__import__``, ``importorskip``, ``import_module`` or ``os.system``/``popen``/
``exec*``/``spawn*``, and reads no other attribute of ``envs`` (``envs.rigid_body_sync_v0``
loads the adapter without an import statement). Read from the file's syntax tree, so a test
that adds another import takes its file out by itself.
"""
from __future__ import annotations

import ast
import functools
import sys

import pytest

_LIBRARIES = {"numpy", "scipy", "numba", "pytest"}
_CORE_MODULES = ("envs.core", "envs.config", "envs.scenarios", "envs.graph")
_FROM_ENVS = {"Config", "Graph", "ObservationLayout", "SCENARIOS", "make_config", "core",
              "config", "scenarios", "graph"}
_RUNS_ANYTHING = {"subprocess", "importlib", "runpy", "multiprocessing"}
_RUNS_CODE = {"__import__", "exec", "eval", "compile"}
#: attribute calls that import or run code: pytest.importorskip, importlib's, os's
_RUNS_ATTR = {"importorskip", "import_module", "system", "popen", "startfile"}


def _module_ok(name: str) -> bool:
    top = name.split(".")[0]
    if top in _RUNS_ANYTHING:
        return False
    if top in _LIBRARIES or top in sys.stdlib_module_names:
        return True
    return any(name == m or name.startswith(m + ".") for m in _CORE_MODULES)


@functools.lru_cache(maxsize=None)
def gym_free(path: str) -> bool:
    """Whether the test file at ``path`` imports only what cannot depend on Gymnasium."""
    with open(path, encoding="utf-8") as f:
        tree = ast.parse(f.read(), path)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            if not all(_module_ok(a.name) for a in node.names):
                return False
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # a relative import: another test file's helpers
                return False
            if node.module == "envs":
                if not all(a.name in _FROM_ENVS for a in node.names):
                    return False
            elif not _module_ok(node.module or ""):
                return False
        elif isinstance(node, ast.Call) and getattr(node.func, "id", None) in _RUNS_CODE:
            return False
        elif isinstance(node, ast.Attribute):
            if node.attr in _RUNS_ATTR or node.attr.startswith(("exec", "spawn")):
                return False
            if isinstance(node.value, ast.Name) and node.value.id == "envs" and \
                    node.attr not in _FROM_ENVS:
                return False
    return True


def pytest_collection_modifyitems(config, items):
    for item in items:
        if gym_free(str(item.path)):
            item.add_marker(pytest.mark.gym_free)
