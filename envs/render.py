"""Matplotlib renderer of ``rigid_body_sync_v0`` (issue 2).

Bodies are axis triads (body ``x`` red, ``y`` green, ``z`` blue: the columns of ``R_i``, SPEC 1)
inside a grey circle of the collision radius ``r`` (its outline as seen by the camera); graph
edges are lines between graph neighbours (both ways dark grey, one way light grey dashed), fading
with length, so that the long edges of a scattered start (a grid graph over random lattice sites)
do not hide the bodies; obstacles are wireframe spheres (planar: filled discs, the section by the
plane ``z = 0``). The camera is fixed for an episode (see :func:`scene_box`); the planar variant
is drawn top-down. Titles carry the scenario, step and time.

``rgb`` draws on a private ``matplotlib.figure.Figure`` with ``FigureCanvasAgg`` (no pyplot state,
works headless) and blits: the static background (axes, obstacles) is drawn once per episode and
only the edges, triads and title are redrawn per frame. ``show`` uses a pyplot window; on a
non-interactive backend (Agg) it only draws. matplotlib is imported here only, so the env imports
without it.
"""
from __future__ import annotations

import numpy as np

AXIS_COLOURS = ("#d62728", "#2ca02c", "#1f77b4")  # body x, y, z
EDGE_COLOUR = "#4d4d4d"  # w_ij > 0 and w_ji > 0
DIRECTED_EDGE_COLOUR = "#b8b8b8"  # one way only
OBSTACLE_COLOUR = "#ff7f0e"
BODY_COLOUR = "#9a9a9a"  # the collision-radius circle
_MIN_EDGE_ALPHA = 0.2  # the longest edges still show faintly


def graph_edges(weights) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs ``(i, j)`` of a weight matrix (dense or scipy sparse): undirected (``i < j``,
    both weights > 0) and one-way (``w_ij > 0 = w_ji``: ``i`` hears ``j``, SPEC 3)."""
    from scipy import sparse

    A = sparse.csr_matrix(weights) > 0
    A.setdiag(False)
    A.eliminate_zeros()
    mutual = A.multiply(A.T)
    both = np.stack(sparse.triu(mutual, 1).nonzero(), axis=-1)
    one = np.stack((A != mutual).nonzero(), axis=-1)  # mutual is inside A
    return _sorted_pairs(both), _sorted_pairs(one)


def _sorted_pairs(pairs) -> np.ndarray:
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]


def formation_goal(config, p0, gamma=None) -> np.ndarray:
    """Where the bodies are heading at the start (n, 3): ``zbar - d_i`` with ``zbar = gamma^T
    (p0 + d) / sum(gamma)``, what the consensus term conserves (``L^T gamma = 0``, SPEC 3, 4)."""
    d = np.asarray(config.offsets, dtype=float)
    gamma = config.graph.gamma if gamma is None else np.asarray(gamma, dtype=float)
    return (gamma / gamma.sum()) @ (np.asarray(p0, dtype=float) + d) - d


def edge_alpha(lengths, reference: float) -> np.ndarray:
    """Opacity of edges of ``lengths``: 1 up to ``reference``, then falling as
    ``reference / length`` to :data:`_MIN_EDGE_ALPHA`."""
    lengths = np.asarray(lengths, dtype=float)
    return np.clip(reference / np.maximum(lengths, 1e-12), _MIN_EDGE_ALPHA, 1.0)


def scene_box(config, p0, gamma=None) -> tuple[np.ndarray, np.ndarray, float]:
    """``(centre (3,), half sides (3,), triad length)`` of the fixed camera's box.

    The box holds the initial positions ``p0``, the formation the bodies are heading for and the
    obstacles. The formation is ``p_i = zbar - d_i`` with ``zbar = gamma^T (p0 + d) / sum(gamma)``,
    the quantity the consensus term conserves (``L^T gamma = 0``, SPEC 3, 4), and again shifted by
    ``v_c T`` (``T = max_steps dt``) when the reference moves (SPEC 5). Axes share one scale (the
    3D box aspect follows the half sides), no half side is below 30% of the largest, and the
    triad length is 5% of the largest side, at most ``0.6 R`` (``R`` the avoidance radius).
    Planar: ``z`` is unused (half side 0). ``gamma`` defaults to ``config.graph.gamma``.
    """
    p0 = np.asarray(p0, dtype=float)
    goal = formation_goal(config, p0, gamma)
    drift = np.asarray(config.v_c, dtype=float) * config.max_steps * config.dt
    lo = [p0, goal, goal + drift]
    hi = list(lo)
    if len(config.obstacles):
        c, rho = config.obstacle_centres, config.obstacle_radii[:, None]
        lo.append(c - rho)
        hi.append(c + rho)
    lo = np.min(np.concatenate(lo), axis=0)
    hi = np.max(np.concatenate(hi), axis=0)
    k = 2 if config.planar else 3
    centre = 0.5 * (lo + hi)
    half = np.zeros(3)
    half[:k] = 0.5 * (hi[:k] - lo[:k])
    side = max(2.0 * float(half.max()), 4.0 * config.avoidance_radius)
    triad = min(0.05 * side, 0.6 * config.avoidance_radius)
    half[:k] = np.maximum(half[:k], 0.3 * 0.5 * side) + triad + 0.05 * side
    if config.planar:
        centre[2] = 0.0
    return centre, half, triad


def body_outline(config, elev: float, azim: float, n_pts: int = 25) -> np.ndarray:
    """Offsets (n_pts, 3) of a circle of the collision radius ``r`` in the plane facing the
    camera (planar: the xy-plane): with an orthographic camera and one scale on all axes, the
    outline of the sphere within which another body collides."""
    t = np.linspace(0.0, 2.0 * np.pi, n_pts)
    if config.planar:
        u, v = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    else:
        e, a = np.radians(elev), np.radians(azim)
        u = np.array([-np.sin(a), np.cos(a), 0.0])  # screen right
        v = np.array([-np.sin(e) * np.cos(a), -np.sin(e) * np.sin(a), np.cos(e)])  # screen up
    return config.collision_radius * (np.cos(t)[:, None] * u + np.sin(t)[:, None] * v)


def _sphere_wireframe(centre, radius, n_lat=5, n_lon=6, n_pts=33) -> np.ndarray:
    """Polylines (n_lat + n_lon, n_pts, 3): parallels and meridians of a sphere."""
    t = np.linspace(0.0, 2.0 * np.pi, n_pts)
    lines = []
    for lat in np.linspace(-np.pi / 2, np.pi / 2, n_lat + 2)[1:-1]:
        lines.append(np.stack([np.cos(lat) * np.cos(t), np.cos(lat) * np.sin(t),
                               np.full_like(t, np.sin(lat))], axis=-1))
    for lon in np.pi * np.arange(n_lon) / n_lon:
        lines.append(np.stack([np.cos(t) * np.cos(lon), np.cos(t) * np.sin(lon), np.sin(t)],
                              axis=-1))
    return centre + radius * np.asarray(lines)


class _View:
    """One figure with the scene's artists; ``blit`` redraws only the moving ones."""

    def __init__(self, fig, renderer: Renderer, blit: bool):
        from matplotlib.collections import LineCollection, PatchCollection
        from matplotlib.colors import to_rgba
        from matplotlib.lines import Line2D
        from matplotlib.patches import Circle

        self.fig, self.blit, self.background = fig, blit, None
        cfg = renderer.config
        self.planar = cfg.planar
        if self.planar:
            ax = fig.add_axes((0.1, 0.08, 0.85, 0.82))
            ax.set_aspect("equal")
            ax.grid(True, alpha=0.3)
            ax.set_axisbelow(True)  # grid under the discs
            ax.set_xlabel("x")
            ax.set_ylabel("y")
            Lines = LineCollection
            if len(cfg.obstacles):
                discs = [Circle(c[:2], rho) for c, rho in
                         zip(cfg.obstacle_centres, cfg.obstacle_radii)]
                ax.add_collection(PatchCollection(discs, facecolor=OBSTACLE_COLOUR, alpha=0.55,
                                                  edgecolor=OBSTACLE_COLOUR, linewidth=1.0))
        else:
            from mpl_toolkits.mplot3d.art3d import Line3DCollection

            # narrower than the figure: the z label sits right of the box and must stay inside
            ax = fig.add_axes((0.0, 0.02, 0.9, 0.9), projection="3d", proj_type="ortho")
            ax.view_init(elev=renderer.elev, azim=renderer.azim)
            ax.set_xlabel("x")
            ax.set_ylabel("y")
            ax.set_zlabel("z", labelpad=-2)
            ax.tick_params(labelsize=7, pad=0)
            ax.locator_params(axis="z", nbins=4)
            Lines = Line3DCollection
            if len(cfg.obstacles):
                wire = np.concatenate([_sphere_wireframe(c, rho) for c, rho in
                                       zip(cfg.obstacle_centres, cfg.obstacle_radii)])
                ax.add_collection(Line3DCollection(wire, colors=OBSTACLE_COLOUR, linewidths=1.0))
        self.ax = ax
        dim = 2 if self.planar else 3
        n_axes = 2 if self.planar else 3
        n = cfg.n_agents
        self.edges = Lines(np.zeros((len(renderer.edges), 2, dim)), colors=EDGE_COLOUR,
                           linewidths=1.0)
        self.directed = Lines(np.zeros((len(renderer.directed), 2, dim)),
                              colors=DIRECTED_EDGE_COLOUR, linewidths=1.0, linestyles="--")
        self.triads = Lines(np.zeros((n_axes * n, 2, dim)), linewidths=1.8,
                            colors=np.repeat(AXIS_COLOURS[:n_axes], n))
        self.rings = Lines(np.zeros((n, 2, dim)), colors=BODY_COLOUR, linewidths=0.8)
        self.edge_rgba = np.tile(to_rgba(EDGE_COLOUR), (len(renderer.edges), 1))
        self.directed_rgba = np.tile(to_rgba(DIRECTED_EDGE_COLOUR), (len(renderer.directed), 1))
        self.moving = [self.directed, self.edges, self.rings, self.triads]
        for art in self.moving:
            ax.add_collection(art)
        if self.planar:  # body z points at the viewer: a blue dot
            self.dots = Line2D([], [], linestyle="none", marker="o", markersize=2.5,
                               color=AXIS_COLOURS[2])
            ax.add_line(self.dots)
            self.moving.append(self.dots)
        self.title = ax.set_title(" ", fontsize=10)
        self.moving.append(self.title)
        for art in self.moving:
            art.set_animated(blit)
        self.set_box(renderer.centre, renderer.half)

    def set_box(self, centre, half):
        lo, hi = centre - half, centre + half
        self.ax.set_xlim(lo[0], hi[0])
        self.ax.set_ylim(lo[1], hi[1])
        if not self.planar:
            self.ax.set_zlim(lo[2], hi[2])
            self.ax.set_box_aspect(half)  # one scale on all axes: spheres stay round
        self.background = None

    def update(self, p, R, renderer, title):
        k = 2 if self.planar else 3
        p = p[:, :k]
        tips = p[None] + renderer.triad_length * np.moveaxis(R[:, :k, :k], 2, 0)  # p_i + L R_i e_a
        segs = np.stack([np.broadcast_to(p, tips.shape), tips], axis=2).reshape(-1, 2, k)
        self.triads.set_segments(segs)
        self.rings.set_segments(p[:, None, :] + renderer.ring[None, :, :k])
        for art, pairs, rgba in ((self.edges, renderer.edges, self.edge_rgba),
                                 (self.directed, renderer.directed, self.directed_rgba)):
            seg = np.stack([p[pairs[:, 0]], p[pairs[:, 1]]], axis=1)
            art.set_segments(seg)
            rgba[:, 3] = edge_alpha(np.linalg.norm(seg[:, 1] - seg[:, 0], axis=-1),
                                    renderer.edge_length)
            art.set_color(rgba)
        if self.planar:
            self.dots.set_data(p[:, 0], p[:, 1])
        self.title.set_text(title)

    def draw_blit(self):
        canvas = self.fig.canvas
        if self.background is None:
            canvas.draw()  # skips the animated (moving) artists
            self.background = canvas.copy_from_bbox(self.fig.bbox)
        else:
            canvas.restore_region(self.background)
        for art in self.moving:
            if hasattr(art, "do_3d_projection"):
                art.do_3d_projection()
            self.ax.draw_artist(art)


class Renderer:
    """Frames of one env: ``Renderer(config, p0)``, then ``rgb(p, R)`` or ``show(p, R)``.

    ``size`` is (width, height) in pixels; ``elev``/``azim`` (degrees) place the 3D camera
    (orthographic, equal aspect, so spheres stay round).
    """

    def __init__(self, config, p0, *, size=(480, 480), dpi=80, elev=30.0, azim=-60.0):
        self.config = config
        self.size, self.dpi, self.elev, self.azim = (int(size[0]), int(size[1])), dpi, elev, azim
        self.edges, self.directed = graph_edges(config.graph.weights_sparse)
        try:
            self._gamma = config.graph.gamma  # a linear solve: once, not per episode
        except ValueError:  # not resolved in float64 (envs.core.graph): it only frames the view,
            self._gamma = np.ones(config.n_agents)  # so the plain mean frames it instead
        self.ring = body_outline(config, elev, azim)
        # edges up to this long (neighbours in formation, or near each other) are drawn solid
        self.edge_length = 1.5 * max(config.avoidance_radius, config.formation_spacing)
        self._views = {}
        self.reset(p0)

    def reset(self, p0) -> None:
        """New episode: refit the fixed camera to ``p0`` (n, 3)."""
        p0 = self._check("p0", p0, (self.config.n_agents, 3))
        self.centre, self.half, self.triad_length = scene_box(self.config, p0, self._gamma)
        for view in self._views.values():
            view.set_box(self.centre, self.half)

    def _check(self, name, x, shape):
        x = np.asarray(x, dtype=float)
        if x.shape != shape:
            raise ValueError(f"render: {name} must have shape {shape}, got {x.shape}")
        if not np.isfinite(x).all():
            raise ValueError(f"render: {name} must be finite")
        return x

    def _title(self, step):
        title = self.config.scenario
        if step is not None:
            title += f"   step {step}   t = {step * self.config.dt:.2f} s"
        return title

    def _update(self, view, p, R, step):
        n = self.config.n_agents
        p = self._check("p", p, (n, 3))
        R = self._check("R", R, (n, 3, 3))
        view.update(p, R, self, self._title(step))

    def _rgb_view(self) -> _View:
        if "rgb" not in self._views:
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            fig = Figure(figsize=(self.size[0] / self.dpi, self.size[1] / self.dpi), dpi=self.dpi)
            FigureCanvasAgg(fig)
            self._views["rgb"] = _View(fig, self, blit=True)
        return self._views["rgb"]

    def rgb(self, p, R, step: int | None = None) -> np.ndarray:
        """The frame (H, W, 3) uint8 of positions ``p`` (n, 3) and rotations ``R`` (n, 3, 3)."""
        view = self._rgb_view()
        self._update(view, p, R, step)
        view.draw_blit()
        return np.asarray(view.fig.canvas.buffer_rgba())[..., :3].copy()

    def show(self, p, R, step: int | None = None) -> None:
        """Draw the frame in a pyplot window (only draws on a non-interactive backend)."""
        import matplotlib.pyplot as plt
        from matplotlib.backend_bases import FigureManagerBase

        view = self._views.get("human")
        if view is None or not plt.fignum_exists(view.fig.number):  # first, or window closed
            fig = plt.figure(figsize=(self.size[0] / self.dpi, self.size[1] / self.dpi),
                             dpi=self.dpi)
            view = self._views["human"] = _View(fig, self, blit=False)
        self._update(view, p, R, step)
        manager = view.fig.canvas.manager
        if manager is None or type(manager).show is FigureManagerBase.show:
            view.fig.canvas.draw()  # no GUI (e.g. Agg): nothing to show
        else:
            view.fig.canvas.draw_idle()
            plt.pause(1e-3)

    def pixel(self, points) -> np.ndarray:
        """(col, row) positions (k, 2) in ``rgb`` frames of world points (k, 3)."""
        view = self._rgb_view()
        if view.background is None:
            view.draw_blit()
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        if self.config.planar:
            xy = pts[:, :2]
        else:
            from mpl_toolkits.mplot3d import proj3d

            x, y, _ = proj3d.proj_transform(pts[:, 0], pts[:, 1], pts[:, 2], view.ax.get_proj())
            xy = np.stack([x, y], axis=-1)
        disp = view.ax.transData.transform(xy)
        height = view.fig.canvas.get_width_height()[1]
        return np.stack([disp[:, 0], height - disp[:, 1]], axis=-1)

    def close(self) -> None:
        """Close the window (if any) and drop the figures."""
        view = self._views.pop("human", None)
        if view is not None:
            import matplotlib.pyplot as plt

            plt.close(view.fig)
        self._views.clear()
