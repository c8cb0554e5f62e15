"""Rigid bodies in SE(3) synchronizing over a graph: the environment package.

``from envs import rigid_body_sync_v0`` gives the PettingZoo env; importing ``envs`` itself loads
only the array core (no Gymnasium or PettingZoo).
"""
from .config import Config
from .core.graph import Graph
from .core.layout import ObservationLayout
from .scenarios import SCENARIOS, make_config

__all__ = ["Config", "Graph", "ObservationLayout", "SCENARIOS", "make_config",
           "rigid_body_sync_v0"]


def __getattr__(name):
    # ``envs.rigid_body_sync_v0`` on first use, so that ``import envs`` stays free of PettingZoo
    if name == "rigid_body_sync_v0":
        import importlib

        return importlib.import_module(".rigid_body_sync_v0", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
