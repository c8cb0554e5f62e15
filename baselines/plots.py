"""PNG plots and a GIF of evaluation results (matplotlib without pyplot, imageio).

Time plots show the median over episodes with the band between the 25th and 75th percentiles;
an episode that ended early (a collision) holds its last value to the end, so that every time
shows all episodes (and a failed one keeps counting as failed).
"""
from __future__ import annotations

import math
import os

import numpy as np
from matplotlib.figure import Figure

from .episode_metrics import band, padded  # noqa: F401  (re-exported: their old home)

#: series key -> (file stem, y label, log scale)
TIME_PLOTS = {
    "e_p": ("position_error", "position error $e_p$", True),
    "e_R": ("attitude_error", "attitude error $e_R$ (rad)", True),
    "clearance": ("clearance", "smallest clearance $\\min d - r$", False),
    "potential": ("potential", "$V_c$", True),
}


def plot_time(t, values: np.ndarray, path: str, ylabel: str, *, log: bool, title: str = "",
              hline: float | None = None, hlabel: str = "", ended_early: int = 0) -> bool:
    """Median and IQR band of ``values`` (E, T) against ``t`` (T,) to ``path``; False (nothing
    written) when every value is NaN. ``ended_early`` only labels the legend."""
    if not np.isfinite(values).any():
        return False
    med, lo, hi = band(values)
    if log:  # a log axis cannot show 0, nor usefully rounding noise far below the peak
        pos = values[np.isfinite(values) & (values > 0)]
        floor = max(float(pos.min()), 1e-16 * float(pos.max())) if pos.size else 1.0
        med, lo, hi = (np.maximum(x, floor) for x in (med, lo, hi))
    fig = Figure(figsize=(6.4, 4.0), layout="constrained")
    ax = fig.add_subplot()
    E = values.shape[0]
    ax.fill_between(t, lo, hi, alpha=0.3, linewidth=0, label="25-75 %" if E > 1 else None)
    label = f"median of {E}" if E > 1 else "episode"
    if ended_early:
        label += f" ({ended_early} ended early, last value held)"
    ax.plot(t, med, linewidth=1.5, label=label)
    if hline is not None and (not log or hline > 0):
        ax.axhline(hline, color="k", linestyle="--", linewidth=0.8, label=hlabel or None)
    if log:
        ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=100)
    return True


def plot_trajectory(positions: np.ndarray, cfg, path: str, title: str = "") -> Figure:
    """Positions (T + 1, n, 3) of one episode: 3D lines (one scale on every axis, so spheres are
    round), or 2D for the planar variant; circles mark the starts, crosses the ends, grey squares
    the target formation ``zbar - d_i`` placed at the final mean ``zbar`` of ``p_i + d_i``;
    obstacles drawn to scale. A legend says which is which. Returns the figure (saved to
    ``path``)."""
    from matplotlib.lines import Line2D

    planar = bool(cfg.planar)
    fig = Figure(figsize=(6.4, 6.0), layout="constrained" if planar else None)
    # 3D: narrower than the figure, as constrained layout would cut off the z label
    ax = fig.add_subplot() if planar else fig.add_axes((0.0, 0.02, 0.9, 0.9), projection="3d")
    n = positions.shape[1]
    dims = 2 if planar else 3
    for i in range(n):
        xyz = [positions[:, i, k] for k in range(dims)]
        (line,) = ax.plot(*xyz, linewidth=1.0)
        ax.scatter(*[[x[0]] for x in xyz], color=line.get_color(), marker="o", s=12)
        ax.scatter(*[[x[-1]] for x in xyz], color=line.get_color(), marker="x", s=20)
    d = np.asarray(cfg.offsets, dtype=float)
    target = (positions[-1] + d).mean(axis=0) - d
    ax.scatter(*[target[:, k] for k in range(dims)], marker="s", s=40, facecolors="none",
               edgecolors="0.35", linewidths=1.0, gid="target")
    obstacles = np.asarray(cfg.obstacles, dtype=float).reshape(-1, 4)
    u = np.linspace(0, 2 * math.pi, 32)
    for x, y, z, rho in obstacles:
        if planar:
            ax.fill(x + rho * np.cos(u), y + rho * np.sin(u), color="0.6", alpha=0.5)
        else:
            v = np.linspace(0, math.pi, 16)
            ax.plot_wireframe(x + rho * np.outer(np.cos(u), np.sin(v)),
                              y + rho * np.outer(np.sin(u), np.sin(v)),
                              z + rho * np.outer(np.ones_like(u), np.cos(v)),
                              color="0.5", linewidth=0.4)
    pts = np.concatenate([positions.reshape(-1, 3), target])
    if len(obstacles):
        pts = np.concatenate([pts, obstacles[:, :3] - obstacles[:, 3:],
                              obstacles[:, :3] + obstacles[:, 3:]])
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    if planar:
        ax.set_aspect("equal", adjustable="datalim")
    else:
        centre, half = equal_box(pts)
        for k, setter in enumerate((ax.set_xlim, ax.set_ylim, ax.set_zlim)):
            setter(centre[k] - half[k], centre[k] + half[k])
        ax.set_box_aspect(half)  # limits and box in proportion: one scale on all axes
        ax.set_zlabel("z", labelpad=-2)
        ax.locator_params(axis="z", nbins=3)  # a flat box has room for few z ticks
    handles = [Line2D([], [], color="k", marker="o", linestyle="none", markersize=4,
                      label="start"),
               Line2D([], [], color="k", marker="x", linestyle="none", markersize=5,
                      label="end"),
               Line2D([], [], color="0.35", marker="s", linestyle="none", markersize=6,
                      markerfacecolor="none", label="target formation (at the final mean)")]
    if len(obstacles):
        handles.append(Line2D([], [], color="0.5", linewidth=2, label="obstacle"))
    ax.legend(handles=handles, fontsize=8, loc="upper left")
    ax.set_title(title, fontsize=10)
    fig.savefig(path, dpi=100)
    return fig


def equal_box(points, floor: float = 0.25) -> tuple:
    """``(centre (3,), half sides (3,))`` of a box around ``points`` (k, 3) with a small margin;
    no half side below ``floor`` times the largest, so that a flat scene keeps some depth."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    half = 0.5 * (hi - lo) * 1.05
    big = max(float(half.max()), 1e-9)
    return 0.5 * (lo + hi), np.maximum(half, floor * big)


def write_gif(positions, rotations, cfg, path: str, *, max_frames: int = 150, fps: int = 15,
              renderer_factory=None) -> int:
    """Animate one episode's poses with the env's renderer (``envs.render.Renderer(config, p0)``,
    ``.rgb(p, R, step=k) -> uint8 (H, W, 3)``, titled with the step and time) into a GIF;
    returns the number of frames. At most ``max_frames`` evenly strided frames (the last one
    always). Raises ``RuntimeError`` if the renderer is not available."""
    import imageio.v3 as iio

    if renderer_factory is None:
        try:
            from envs.render import Renderer as renderer_factory
        except ImportError as err:
            raise RuntimeError(f"gif needs the env's rgb_array renderer envs.render.Renderer, "
                               f"which is not available ({err})") from None
    positions = np.asarray(positions)
    T = positions.shape[0]
    stride = max(1, math.ceil(T / max_frames))
    ks = list(range(0, T, stride))
    if ks[-1] != T - 1:
        ks.append(T - 1)
    renderer = renderer_factory(cfg, positions[0])
    try:
        frames = [np.asarray(renderer.rgb(positions[k], rotations[k], step=k), dtype=np.uint8)
                  for k in ks]
    finally:
        close = getattr(renderer, "close", None)
        if close is not None:
            close()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    iio.imwrite(path, np.stack(frames), extension=".gif", duration=1000.0 / fps, loop=0)
    return len(frames)
