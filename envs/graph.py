"""``envs.graph.Graph``: the communication graph (SPEC 3); it lives in :mod:`envs.core.graph`."""
from .core.graph import GRAPH_NAMES, SEED_LAPLACIAN, Graph

__all__ = ["GRAPH_NAMES", "SEED_LAPLACIAN", "Graph"]
