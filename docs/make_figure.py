"""Regenerate ``docs/img/formation_obstacles.png``, the README picture.

Runs the ``formation_obstacles`` scenario (seed 0) under the SPEC 5.4 avoidance law with
``K = k I``, ``v_c = w_c = 0``:
``v_i = -k R_i^T [sum_j w_ij (z_i - z_j) + sum_j g(p_i - p_j) + sum_k g(p_i - pt_ik)]``
(``= -(k/2) R_i^T grad_{p_i} V_c``, SPEC 5.4, 6), ``w_i = k_e sum_j w_ij sk(R_i^T R_j)``.
The law is computed here from the global poses ``env.unwrapped.poses()``: acceptable for a picture
only (a policy sees observations; the baselines live in ``baselines/``). Three frames (start,
closest pass by the obstacles at ``steps / 4``, end) side by side.

    python docs/make_figure.py [--out docs/img/formation_obstacles.png] [--steps 200]
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

import imageio.v3 as iio
import numpy as np

from envs import rigid_body_sync_v0
from envs.core.potentials import position_gradient
from envs.core.so3 import sk
from envs.render import Renderer


def avoidance_twists(cfg, p, R, k=1.0, k_e=1.0) -> np.ndarray:
    """Body twists (n, 6) of the SPEC 5.4 law from global poses (figure use only)."""
    grad = position_gradient(p, cfg.offsets, cfg.graph.weights, r=cfg.collision_radius,
                             R_avoid=cfg.avoidance_radius, centres=cfg.obstacle_centres,
                             radii=cfg.obstacle_radii, collisions=cfg.collisions)
    v = np.einsum("nji,nj->ni", R, -0.5 * k * grad)  # R_i^T (world velocity)
    rel = np.einsum("ikl,jkm->ijlm", R, R)  # R_i^T R_j
    w = k_e * np.einsum("ij,ijk->ik", cfg.graph.weights, sk(rel))
    return np.concatenate([v, w], axis=-1)


def main(out: Path, steps: int, size: int = 400) -> None:
    env = rigid_body_sync_v0.parallel_env("formation_obstacles")
    raw = env.unwrapped
    cfg = raw.config
    env.reset(seed=0)
    p, R = raw.poses()
    renderer = Renderer(cfg, p, size=(size, size), dpi=72, elev=40.0)
    keep = {0, steps // 4, steps}
    frames = [renderer.rgb(p, R, step=0)]
    info = {}
    for t in range(1, steps + 1):
        actions = raw.action_model.encode(avoidance_twists(cfg, p, R))
        _, _, term, trunc, infos = env.step(
            {a: raw.action_model.unpad(actions, i) for i, a in enumerate(raw.possible_agents)})
        p, R = raw.poses()
        info = infos["body_0"]
        if t in keep:
            frames.append(renderer.rgb(p, R, step=t))
        if any(term.values()) or any(trunc.values()):
            break
    renderer.close()
    out.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(out, np.concatenate(frames, axis=1), optimize=True)
    print(f"{out}: {len(frames)} frames, final e_p = {info['position_error']:.3f}, "
          f"e_R = {info['attitude_error']:.3f}, collisions = {info['collisions']}, "
          f"{out.stat().st_size / 1024:.0f} KB")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path,
                    default=Path(__file__).resolve().parent / "img" / "formation_obstacles.png")
    ap.add_argument("--steps", type=int, default=200)
    args = ap.parse_args()
    main(args.out, args.steps)
