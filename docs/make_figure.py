"""Regenerate ``docs/img/formation_obstacles.png``, the README picture.

Runs the ``formation_obstacles`` scenario (seed 0) under the SPEC 5.4 avoidance law with
``K = k I``, ``v_c = w_c = 0``:
``v_i = -k R_i^T [sum_j w_ij (z_i - z_j) + sum_j g(p_i - p_j) + sum_k g(p_i - pt_ik)]``
(``= -(k/2) R_i^T grad_{p_i} V_c``, SPEC 5.4, 6), ``w_i = k_e sum_j w_ij sk(R_i^T R_j)``.
The law is computed here from the global poses ``env.unwrapped.poses()``: acceptable for a picture
only (a policy sees observations; the baselines live in ``baselines/``). Three frames (start,
closest pass by the obstacles at ``steps / 4``, end) side by side.

    python docs/make_figure.py [--out docs/img/formation_obstacles.png] [--steps 200] [--overwrite]

``--out`` is a ``.png`` path in an existing folder; a file already there is refused (before
anything runs) unless ``--overwrite``, and is replaced only by a complete new picture. Bad
arguments exit 2 with one line on stderr; Ctrl-C stops with one line (exit 130).
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np

DEFAULT_OUT = Path(__file__).resolve().parent / "img" / "formation_obstacles.png"


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line (the usage is in ``--help``)."""

    def error(self, message):
        self.exit(2, f"error: {message} (see --help)\n")


def avoidance_twists(cfg, p, R, k=1.0, k_e=1.0) -> np.ndarray:
    """Body twists (n, 6) of the SPEC 5.4 law from global poses (figure use only)."""
    from envs.core.potentials import position_gradient
    from envs.core.so3 import sk

    grad = position_gradient(p, cfg.offsets, cfg.graph.weights, r=cfg.collision_radius,
                             R_avoid=cfg.avoidance_radius, centres=cfg.obstacle_centres,
                             radii=cfg.obstacle_radii, collisions=cfg.collisions)
    v = np.einsum("nji,nj->ni", R, -0.5 * k * grad)  # R_i^T (world velocity)
    rel = np.einsum("ikl,jkm->ijlm", R, R)  # R_i^T R_j
    w = k_e * np.einsum("ij,ijk->ik", cfg.graph.weights, sk(rel))
    return np.concatenate([v, w], axis=-1)


def check_steps(steps: int, what: str) -> None:
    """``ValueError`` unless ``steps`` is 1 to the scenario's ``max_steps``: beyond, the episode
    ends first and frames would be missing."""
    from envs import make_config

    top = make_config("formation_obstacles").max_steps
    if not 1 <= steps <= top:
        raise ValueError(f"{what}: expected an integer from 1 to the scenario's max_steps "
                         f"({top}), got {steps}")


def draw(steps: int, size: int = 400) -> tuple:
    """Run the episode and return ``(png bytes, number of frames, last info of body_0)``."""
    import imageio.v3 as iio

    from envs import rigid_body_sync_v0
    from envs.render import Renderer

    check_steps(steps, "steps")
    env = rigid_body_sync_v0.parallel_env("formation_obstacles")
    raw = env.unwrapped
    cfg = raw.config
    env.reset(seed=0)
    p, R = raw.poses()
    renderer = Renderer(cfg, p, size=(size, size), dpi=72, elev=40.0)
    keep = {0, steps // 4, steps}
    frames = [renderer.rgb(p, R, step=0)]
    info = {}
    try:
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
    finally:
        renderer.close()
    png = iio.imwrite("<bytes>", np.concatenate(frames, axis=1), extension=".png", optimize=True)
    return png, len(frames), info


def check_out(out: Path, overwrite: bool) -> None:
    """``ValueError`` (one line, naming ``--out``) unless ``out`` is a ``.png`` path in an
    existing, writable folder, and is not there already (or ``overwrite``, and it is a file)."""
    from baselines.output import OutputError, prepare_out_dir

    expected = "expected a .png path in an existing folder"
    if out.is_dir():
        raise ValueError(f"--out {str(out)!r} is a folder; {expected}")
    if out.suffix.lower() != ".png":
        raise ValueError(f"--out {str(out)!r}: {expected} (not a .png name)")
    folder = out.parent
    try:
        if not folder.is_dir():
            what = "is not a folder" if folder.exists() else "does not exist"
            raise ValueError(f"--out {str(out)!r}: {str(folder)!r} {what}; {expected}")
        if out.exists() or out.is_symlink():
            if not out.is_file() or out.is_symlink():
                raise ValueError(f"--out {str(out)!r} is there and is not a regular file; "
                                 "expected a .png path to write")
            if not overwrite:
                raise ValueError(f"--out {str(out)!r} exists; give --overwrite to replace it, "
                                 "or choose another path")
        prepare_out_dir(str(folder), resume=True, lock=False)  # writable (it exists)
    except OutputError as err:
        raise ValueError(f"--out {str(out)!r}: {err}") from None
    except OSError as err:  # e.g. a folder that cannot be searched
        raise ValueError(f"--out {str(out)!r}: {err.strerror or err}; {expected}") from None


def main(argv=None) -> int:
    from baselines.output import write_atomic

    ap = _Parser(prog="python docs/make_figure.py", description=__doc__.splitlines()[0],
                 epilog="Exit status: 0 done, 1 the PNG could not be written, 2 bad arguments "
                        "(one line on stderr), 130 interrupted.")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT,
                    help=f"the .png to write, in an existing folder (default: {DEFAULT_OUT})")
    ap.add_argument("--steps", type=int, default=200,
                    help="steps to run (1 to the scenario's max_steps, 600; default 200)")
    ap.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    args = ap.parse_args(argv)
    try:
        check_steps(args.steps, "--steps")
        check_out(args.out, args.overwrite)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    try:
        png, nframes, info = draw(args.steps)
        try:
            write_atomic(str(args.out), png)
        except OSError as err:
            print(f"error: cannot write {args.out}: {err.strerror or err}", file=sys.stderr)
            return 1
    except KeyboardInterrupt:
        print(f"interrupted: {args.out} not written", file=sys.stderr)
        return 130
    print(f"{args.out}: {nframes} frames, final e_p = {info['position_error']:.3f}, "
          f"e_R = {info['attitude_error']:.3f}, collisions = {info['collisions']}, "
          f"{len(png) / 1024:.0f} KB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
