"""The observation layout, published once by name (no magic slices).

A body's observation is the concatenation of blocks; each block has ``slots`` rows of the same
named fields. Every vector is in the observing body's frame (``R_i^T`` applied):

============  =========  ================================================================
block         slots      fields (size)
============  =========  ================================================================
reference     1          ``v_c`` (3) = ``R_i^T v_c``, ``w_c`` (3)
neighbours    max deg    ``offset`` (3) = ``R_i^T (z_j - z_i)``, ``attitude`` (9) = ``R_i^T R_j``
                         row-major, ``weight`` (1) = ``w_ij``, ``mask`` (1)
nearby        n_nearby   ``position`` (3) = ``R_i^T (p_j - p_i)``, ``mask`` (1); nearest bodies
                         within ``sensing_radius``, graph neighbours or not, nearest first
obstacles     n_obst     ``point`` (3) = ``R_i^T (pt_ik - p_i)``, ``mask`` (1); nearest obstacle
                         surfaces within ``sensing_radius``, nearest first
============  =========  ================================================================

Graph-neighbour slots follow the order of ``j`` in ``N_i``. Empty slots are all zero (mask 0).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Block:
    name: str
    slots: int
    fields: tuple  # ((field name, size), ...)
    offset: int

    @property
    def width(self) -> int:
        return sum(size for _, size in self.fields)

    @property
    def size(self) -> int:
        return self.slots * self.width

    def field_offset(self, field: str) -> int:
        off = 0
        for name, size in self.fields:
            if name == field:
                return off
            off += size
        raise KeyError(f"observation block {self.name!r} has no field {field!r}; "
                       f"fields: {[f for f, _ in self.fields]}")


REFERENCE_FIELDS = (("v_c", 3), ("w_c", 3))
NEIGHBOUR_FIELDS = (("offset", 3), ("attitude", 9), ("weight", 1), ("mask", 1))
NEARBY_FIELDS = (("position", 3), ("mask", 1))
OBSTACLE_FIELDS = (("point", 3), ("mask", 1))


class ObservationLayout:
    """Names, offsets and sizes of every observation entry.

    ``layout.get(obs, "neighbours", "offset")`` returns shape ``(..., slots, 3)`` from
    observations of shape ``(..., size)``; ``layout.block("nearby").slots`` and so on.
    """

    def __init__(self, max_degree: int, n_nearby: int, n_obstacles: int):
        blocks = []
        off = 0
        for name, slots, fields in (
            ("reference", 1, REFERENCE_FIELDS),
            ("neighbours", max_degree, NEIGHBOUR_FIELDS),
            ("nearby", n_nearby, NEARBY_FIELDS),
            ("obstacles", n_obstacles, OBSTACLE_FIELDS),
        ):
            b = Block(name, int(slots), fields, off)
            blocks.append(b)
            off += b.size
        self.blocks = tuple(blocks)
        self.size = off
        self._by_name = {b.name: b for b in blocks}

    def block(self, name: str) -> Block:
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"observation has no block {name!r}; blocks: {list(self._by_name)}") \
                from None

    def get(self, obs: np.ndarray, block: str, field: str) -> np.ndarray:
        """The field of every slot of ``block``: shape ``(..., slots, field size)``.
        ``ValueError`` unless ``obs`` has :attr:`size` entries on its last axis (another
        layout's observation would be sliced into wrong fields)."""
        b = self.block(block)
        size = dict(b.fields)[field] if field in dict(b.fields) else None
        start = b.field_offset(field)
        obs = np.asarray(obs)
        if obs.ndim == 0 or obs.shape[-1] != self.size:
            hint = " (a dict of observations: stack its values first)" \
                if obs.dtype == object and obs.ndim == 0 else ""
            raise ValueError(f"observation layout: observations must have {self.size} entries "
                             f"on their last axis ({self!r}), got shape {obs.shape}{hint}")
        rows = obs[..., b.offset : b.offset + b.size]
        rows = rows.reshape(rows.shape[:-1] + (b.slots, b.width))
        return rows[..., start : start + size]

    def names(self) -> list:
        """Flat name of every entry, e.g. ``neighbours[1].attitude[4]``."""
        out = []
        for b in self.blocks:
            for s in range(b.slots):
                for f, size in b.fields:
                    out.extend(f"{b.name}[{s}].{f}[{k}]" for k in range(size))
        return out

    def as_dict(self) -> dict:
        return {b.name: {"offset": b.offset, "slots": b.slots, "fields": dict(b.fields)}
                for b in self.blocks}

    def __repr__(self) -> str:
        parts = ", ".join(f"{b.name}: {b.slots} x {b.width}" for b in self.blocks)
        return f"ObservationLayout(size={self.size}; {parts})"
