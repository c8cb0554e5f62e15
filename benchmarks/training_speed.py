"""How fast the SB3 vector env runs, and how PPO's wall time splits between env and learner.

    python benchmarks/training_speed.py            # about 2 minutes
    python benchmarks/training_speed.py --quick    # about 20 s

1. ``training.make_vec_env`` with random actions, one numba thread (training's default):
   agent-steps per second at 1, 64 and 1,024 envs of 10 bodies (``crowd`` with ``n_agents=10``,
   collisions on, auto-resets included), bare
   and through the safety filter (``baselines.safety``), as training with ``safety_filter`` runs.
2. A PPO run with the shipped ``sync`` config's settings (32 envs): the time spent inside the vec
   env (``step_wait`` and ``reset``) against the whole ``learn`` call, one torch thread.

Figures depend on the machine's load (these are 2-core machines shared with other jobs): each
section prints its own rates; compare rows of one run, not runs.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from training import make_vec_env  # noqa: E402
from training.train import action_filter  # noqa: E402


def vec_rate(num_envs: int, seconds: float, safety: bool) -> float:
    v = make_vec_env("crowd", num_envs, seed=0, threads=1, n_agents=10)
    if safety:
        v.action_filter = action_filter({"residual": None, "safety_filter": True}, v)
    v.reset()
    rng = np.random.default_rng(0)
    acts = [rng.uniform(-1, 1, (v.num_envs, v.action_size)).astype(np.float32) for _ in range(8)]
    for k in range(3):  # compile and warm up
        v.step(acts[k])
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        v.step(acts[steps % 8])
        steps += 1
    return steps * v.num_envs / (time.perf_counter() - t0)


def ppo_split(timesteps: int) -> dict:
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.vec_env import VecNormalize

    from training.config import config_path, learning_rate, load_config

    torch.set_num_threads(1)
    cfg = load_config(config_path("sync"))
    v = make_vec_env(cfg["scenario"], cfg["num_envs"], seed=0, threads=cfg["env_threads"],
                     **cfg["overrides"])
    spent = {"env": 0.0}
    step_wait, reset = v.step_wait, v.reset

    def timed(f):
        def g(*a, **k):
            t = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                spent["env"] += time.perf_counter() - t
        return g

    v.step_wait, v.reset = timed(step_wait), timed(reset)
    norm = VecNormalize(v, gamma=cfg["ppo"]["gamma"], **cfg["vec_normalize"])
    pol = cfg["policy"]
    ppo = dict(cfg["ppo"], learning_rate=learning_rate(cfg["ppo"]["learning_rate"]))
    model = PPO("MlpPolicy", norm, seed=0, device="cpu", policy_kwargs=dict(
        net_arch=pol["net_arch"], log_std_init=pol["log_std_init"],
        activation_fn=torch.nn.Tanh), **ppo)
    model.set_logger(Logger(folder=None, output_formats=[]))  # SB3's default makes a /tmp folder
    model.learn(cfg["ppo"]["n_steps"] * v.num_envs)  # warm-up rollout (compiles)
    spent["env"] = 0.0
    t0 = time.perf_counter()
    model.learn(timesteps, reset_num_timesteps=False)
    wall = time.perf_counter() - t0
    return {"wall_s": wall, "env_s": spent["env"], "agent_steps_per_s": timesteps / wall}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="shorter timings")
    args = p.parse_args(argv)
    secs = 1.0 if args.quick else 4.0
    print(f"load average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    print("\nvector env, random actions, crowd with 10 bodies (agent-steps/s)")
    print(f"{'envs':>6} {'bare':>12} {'safety filter':>14}")
    for E in (1, 64, 1024):
        bare = vec_rate(E, secs, False)
        safe = vec_rate(E, secs, True)
        print(f"{E:>6} {bare:>12,.0f} {safe:>14,.0f}")
    steps = 100_000 if args.quick else 500_000
    r = ppo_split(steps)
    print(f"\nPPO, sync config (32 envs x 4 bodies), {steps:,} agent-steps, one torch thread:")
    print(f"  {r['agent_steps_per_s']:,.0f} agent-steps/s; wall {r['wall_s']:.1f} s, of which the "
          f"vec env {r['env_s']:.1f} s ({100 * r['env_s'] / r['wall_s']:.1f} %)")
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
