"""The renderer (envs/render.py): frames, fixed camera, triad colours, obstacles, human mode."""
import os
import subprocess
import sys
import warnings

os.environ.setdefault("MPLBACKEND", "Agg")  # before anything imports pyplot: headless

import numpy as np
import pytest
from matplotlib.colors import to_rgb
from pettingzoo.test import render_test

from envs import rigid_body_sync_v0
from envs.core.so3 import exp_so3, random_rotations
from envs.render import (AXIS_COLOURS, BODY_COLOUR, EDGE_COLOUR, OBSTACLE_COLOUR, Renderer,
                         edge_alpha, graph_edges, scene_box)
from envs.scenarios import make_config


def _mask(frame, colour, tol=40.0):
    """Pixels within ``tol`` (RGB, 0-255) of ``colour``."""
    c = 255.0 * np.asarray(to_rgb(colour))
    return np.linalg.norm(frame.astype(float) - c, axis=-1) < tol


def _identity(n):
    return np.repeat(np.eye(3)[None], n, axis=0)


def _random_actions(env, rng):
    return {a: rng.uniform(-1, 1, env.action_space(a).shape).astype(np.float32)
            for a in env.agents}


def test_rgb_frames_uint8_same_size_every_step():
    env = rigid_body_sync_v0.parallel_env("formation_obstacles", render_mode="rgb_array",
                                          max_steps=5)
    rng = np.random.default_rng(0)
    shapes = set()
    for seed in (0, 1):  # two episodes: the camera refit on reset keeps the size
        env.reset(seed=seed)
        frame = env.render()
        frames = [frame]
        while env.agents:
            env.step(_random_actions(env, rng))
            frames.append(env.render())
        for f in frames:
            assert isinstance(f, np.ndarray) and f.dtype == np.uint8 and f.ndim == 3
            shapes.add(f.shape)
        assert len(frames) == 6
    assert shapes == {(480, 480, 3)}
    env.close()


@pytest.mark.parametrize("scenario", ["formation_obstacles", "unicycle"])
def test_frames_change_with_poses_and_repeat_for_identical_poses(scenario):
    cfg = make_config(scenario)
    env = rigid_body_sync_v0.parallel_env(scenario)
    env.reset(seed=3)
    p, R = env.unwrapped.poses()
    r = Renderer(cfg, p)
    first = r.rgb(p, R)
    assert np.array_equal(r.rgb(p, R), first)
    moved = p.copy()
    moved[0, :2] += 0.5
    f_moved = r.rgb(moved, R)
    assert not np.array_equal(f_moved, first)
    turned = R.copy()
    turned[1] = turned[1] @ exp_so3(np.array([0.0, 0.0, 1.0]))
    f_turned = r.rgb(p, turned)
    assert not np.array_equal(f_turned, first)
    # blitting leaves no residue of earlier frames
    assert np.array_equal(r.rgb(p, R), first)
    assert np.array_equal(r.rgb(moved, R), f_moved)
    r.close()


def test_pettingzoo_render_test():
    # render_test drives env.agent_iter / env.last: the AEC env
    render_test(lambda render_mode: rigid_body_sync_v0.env(
        "formation_obstacles", render_mode=render_mode, max_steps=5))


def test_human_mode_returns_none_headless(monkeypatch):
    monkeypatch.setenv("MPLBACKEND", "Agg")
    import matplotlib
    import matplotlib.pyplot as plt

    matplotlib.use("Agg")
    before = set(plt.get_fignums())
    env = rigid_body_sync_v0.parallel_env("formation_obstacles", render_mode="human",
                                          max_steps=3)
    rng = np.random.default_rng(1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # e.g. "FigureCanvasAgg is non-interactive"
        env.reset(seed=0)
        assert env.render() is None
        env.step(_random_actions(env, rng))  # step renders in human mode
        assert env.render() is None
        opened = set(plt.get_fignums()) - before
        assert len(opened) == 1
        env.close()
    assert set(plt.get_fignums()) == before


@pytest.mark.parametrize("planar", [False, True])
def test_triad_axes_point_along_rotation_columns(planar):
    # two bodies far apart; body 0 turned by 90 deg about z: body x -> world y, body y -> -x
    cfg = make_config("unicycle" if planar else "formation_obstacles", n_agents=2,
                      obstacles=(), offsets="none", collisions=False)
    p = np.array([[0.0, 0.0, 0.0], [6.0, 0.0, 0.0]])
    R = _identity(2)
    R[0] = exp_so3(np.array([0.0, 0.0, np.pi / 2]))
    if not planar:  # tilt so that body z is not along the view direction
        R[0] = R[0] @ exp_so3(np.array([0.3, 0.0, 0.0]))
    r = Renderer(cfg, p)
    frame = r.rgb(p, R)
    centre = r.pixel(p[:1])[0]
    L = r.triad_length
    reach = np.linalg.norm(r.pixel(p[:1] + L * np.eye(3)) - centre, axis=-1).max()
    rows, cols = np.indices(frame.shape[:2])
    near = np.hypot(cols - centre[0], rows - centre[1]) < 1.3 * reach
    for a in range(2 if planar else 3):
        m = _mask(frame, AXIS_COLOURS[a]) & near
        assert m.sum() >= 5, f"axis {a}: no pixels of its colour"
        got = np.array([cols[m].mean(), rows[m].mean()])
        want = r.pixel(p[:1] + 0.5 * L * R[0][:, a])[0]
        assert np.linalg.norm(got - want) < 0.2 * reach, (a, got, want)
    r.close()


def test_obstacle_drawn_where_it_is_3d():
    cen = np.array([1.5, -1.0, 0.5])
    cfg = make_config("formation_obstacles", obstacles=[(*cen, 0.8)])
    env = rigid_body_sync_v0.parallel_env("formation_obstacles", obstacles=[(*cen, 0.8)])
    env.reset(seed=0)
    p, R = env.unwrapped.poses()
    r = Renderer(cfg, p)
    frame = r.rgb(p, R)
    m = _mask(frame, OBSTACLE_COLOUR)
    rows, cols = np.nonzero(m)
    assert len(rows) > 50
    c_px = r.pixel(cen)[0]
    # silhouette radius in pixels: farthest projected surface point from the projected centre
    u = np.random.default_rng(0).normal(size=(2000, 3))
    surface = cen + 0.8 * u / np.linalg.norm(u, axis=1, keepdims=True)
    rad_px = np.linalg.norm(r.pixel(surface) - c_px, axis=1).max()
    dist = np.hypot(cols - c_px[0], rows - c_px[1])
    assert dist.max() < rad_px + 3
    assert dist.max() > rad_px - 3
    assert np.hypot(cols.mean() - c_px[0], rows.mean() - c_px[1]) < 0.15 * rad_px
    # the colour is the obstacles' own: none without obstacles
    cfg0 = make_config("formation_obstacles", obstacles=())
    assert not _mask(Renderer(cfg0, p).rgb(p, R), OBSTACLE_COLOUR).any()


def test_obstacle_drawn_where_it_is_planar():
    cfg = make_config("unicycle", obstacles=[(1.0, 0.5, 0.0, 0.6)])
    p = np.array([[-2.0, -2.0, 0], [-2.0, 2.0, 0], [2.5, 2.5, 0], [2.5, -2.0, 0],
                  [0.0, -2.5, 0]])
    r = Renderer(cfg, p)
    frame = r.rgb(p, _identity(5))
    # the disc is filled with alpha 0.55 over white
    fill = 0.55 * 255 * np.asarray(to_rgb(OBSTACLE_COLOUR)) + 0.45 * 255
    inside = r.pixel(np.array([[1.07, 0.43, 0], [1.41, 0.63, 0], [0.87, 0.13, 0]]))  # off the grid
    outside = r.pixel(np.array([[1.0 + 0.6 * 1.3, 0.43, 0], [1.07, 0.5 - 0.6 * 1.3, 0]]))
    for c, rr in np.round(inside).astype(int):
        assert np.linalg.norm(frame[rr, c] - fill) < 12
    for c, rr in np.round(outside).astype(int):
        assert np.linalg.norm(frame[rr, c] - fill) > 60


def test_camera_fixed_in_episode_holds_scene_and_refits_on_reset():
    cfg = make_config("formation_obstacles")
    rng = np.random.default_rng(2)
    p0 = rng.uniform(-4, 4, (6, 3))
    centre, half, _ = scene_box(cfg, p0)
    gamma = cfg.graph.gamma / cfg.graph.gamma.sum()
    goal = gamma @ (p0 + cfg.offsets) - cfg.offsets
    pts = np.concatenate([p0, goal, cfg.obstacle_centres + cfg.obstacle_radii[:, None],
                          cfg.obstacle_centres - cfg.obstacle_radii[:, None]])
    assert np.all(np.abs(pts - centre) <= half)
    r = Renderer(cfg, p0)
    probe = np.array([[0.3, -0.2, 0.1]])
    r.rgb(p0, _identity(6))
    px = r.pixel(probe)
    on_screen = r.pixel(pts)
    assert np.all((on_screen >= 0) & (on_screen < 480))
    far = p0 + rng.uniform(-20, 20, (6, 3))  # bodies leave: the camera does not follow
    r.rgb(far, random_rotations(rng, 6))
    assert np.allclose(r.pixel(probe), px)
    r.reset(3.0 * p0)  # a new episode refits
    r.rgb(3.0 * p0, _identity(6))
    assert not np.allclose(r.pixel(probe), px)


def test_graph_edges_cover_each_weight_once():
    cfg = make_config("sync")  # the seed's directed example: some edges one way
    W = cfg.graph.weights
    both, one = graph_edges(W)
    assert len(one) > 0
    seen = {(int(i), int(j)) for i, j in one}
    for i, j in both:
        assert W[i, j] > 0 and W[j, i] > 0 and i < j
        seen |= {(int(i), int(j)), (int(j), int(i))}
    assert seen == {(int(i), int(j)) for i, j in np.argwhere(W > 0) if i != j}
    # and both kinds are drawn
    env = rigid_body_sync_v0.parallel_env("sync", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert _mask(frame, EDGE_COLOUR, tol=20).sum() > 20


def test_bad_poses_raise():
    cfg = make_config("formation_obstacles")
    p = np.zeros((6, 3))
    p[:, 0] = np.arange(6)
    r = Renderer(cfg, p)
    with pytest.raises(ValueError, match=r"p must have shape \(6, 3\)"):
        r.rgb(p[:5], _identity(6))
    with pytest.raises(ValueError, match=r"R must have shape \(6, 3, 3\)"):
        r.rgb(p, _identity(5))
    bad = p.copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match="p must be finite"):
        r.rgb(bad, _identity(6))
    with pytest.raises(ValueError, match="p0 must have shape"):
        r.reset(p[:, :2])


def test_env_imports_without_matplotlib():
    code = ("import sys; from envs import rigid_body_sync_v0; "
            "e = rigid_body_sync_v0.parallel_env('sync'); "
            "assert not any(m.startswith('matplotlib') for m in sys.modules), 'imported'")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


# ---------------------------------------------------------------------------- issue 7, item 6
@pytest.mark.parametrize("scenario", ["formation_obstacles", "crowd", "unicycle"])
def test_every_axis_label_lies_inside_the_frame(scenario):
    env = rigid_body_sync_v0.parallel_env(scenario, render_mode="rgb_array")
    env.reset(seed=0)
    env.render()
    view = env.unwrapped._renderer._views["rgb"]
    fig_box = view.fig.bbox
    axes = [view.ax.xaxis, view.ax.yaxis] + ([] if env.unwrapped.config.planar
                                             else [view.ax.zaxis])
    for axis in axes:
        box = axis.label.get_window_extent(view.fig.canvas.get_renderer())
        assert axis.label.get_text() in "xyz" and axis.label.get_text()
        assert fig_box.x0 <= box.x0 and box.x1 <= fig_box.x1, axis.label.get_text()
        assert fig_box.y0 <= box.y0 and box.y1 <= fig_box.y1, axis.label.get_text()
    env.close()


@pytest.mark.parametrize("planar", [False, True])
def test_each_body_is_drawn_with_a_circle_of_the_collision_radius(planar):
    cfg = make_config("unicycle" if planar else "formation_obstacles", n_agents=2,
                      obstacles=(), offsets="none", collisions=False, collision_radius=0.5,
                      avoidance_radius=1.0, init_spacing=2.0)
    p = np.array([[0.0, 0.0, 0.0], [6.0, 0.0, 0.0]])
    r = Renderer(cfg, p)
    frame = r.rgb(p, _identity(2))
    centre = r.pixel(p[:1])[0]
    ring_px = r.pixel(p[0] + r.ring)
    radius = np.linalg.norm(ring_px - centre, axis=-1)
    # the outline faces the camera: every point of it projects r away from the centre
    assert np.ptp(radius) < 0.02 * radius.mean()
    scale = np.linalg.norm(r.pixel(p[:1] + [[0.0, 1.0, 0.0]])[0] - centre) if planar else \
        radius.mean() / cfg.collision_radius  # one scale on all axes
    assert radius.mean() == pytest.approx(cfg.collision_radius * scale, rel=0.02)
    grey = _mask(frame, BODY_COLOUR, tol=60)
    rows, cols = np.nonzero(grey)
    d = np.hypot(cols - centre[0], rows - centre[1])
    near = d[d < 1.5 * radius.mean()]
    assert len(near) > 20 and np.median(np.abs(near - radius.mean())) < 2.0


@pytest.mark.parametrize("scenario", ["formation_obstacles", "crowd"])
def test_long_edges_fade_and_formation_edges_are_solid(scenario):
    assert edge_alpha([0.0, 1.0, 2.0, 8.0, 1e9], 2.0).tolist() == [1.0, 1.0, 1.0, 0.25, 0.2]
    cfg = make_config(scenario)
    env = rigid_body_sync_v0.parallel_env(scenario, render_mode="rgb_array")
    env.reset(seed=0)
    env.render()
    renderer = env.unwrapped._renderer
    view = renderer._views["rgb"]
    p, _ = env.unwrapped.poses()
    lengths = np.linalg.norm(p[renderer.edges[:, 0]] - p[renderer.edges[:, 1]], axis=-1)
    alpha = view.edges.get_colors()[:, 3]
    assert np.array_equal(alpha, edge_alpha(lengths, renderer.edge_length))
    if scenario == "formation_obstacles":  # a wide ring start: its edges are faint
        assert alpha.max() < 0.5
    renderer.rgb(-np.asarray(cfg.offsets), _identity(cfg.n_agents))  # in formation
    assert np.all(view.edges.get_colors()[:, 3] == 1.0)
    env.close()


def test_graph_edges_from_a_sparse_matrix_match_the_dense_ones():
    for scenario in ("sync", "crowd"):
        g = make_config(scenario).graph
        for a, b in zip(graph_edges(g.weights), graph_edges(g.weights_sparse)):
            assert np.array_equal(a, b)
