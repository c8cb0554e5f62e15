"""RLlib env-runner sampling through the batched Gymnasium vector env beside the per-env path
(``ParallelPettingZooEnv(rigid_body_sync_v0.parallel_env("sync"))``), 1 and 2 env runners, and
Ray-parallel evaluation on 1 and 2 workers, all in one run. Needs the rllib extra.

    python benchmarks/rllib_speed.py [--quick]

Each sampling figure is agent-steps per second of wall time over a fixed amount of work, the
best of three after a warm-up (evaluation: episodes per second, one timed run); the machine's load average is printed before and after, and the ratios are to
the peer measured in this run. Ray runs locally with 2 CPUs; the driver takes none of them (the
runners do the sampling measured here).
"""
from __future__ import annotations

import argparse
import os
import sys
import time


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def _ppo(env, runners: int, slots: int, multi_agent: bool):
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    cfg = (PPOConfig().environment(env, normalize_actions=False, clip_actions=False)  # both clip
           .env_runners(num_env_runners=runners, num_envs_per_env_runner=slots,
                        rollout_fragment_length="auto",
                        gym_env_vectorize_mode="sync" if multi_agent else "vector_entry_point")
           .resources(num_cpus_for_main_process=0)
           .training(train_batch_size_per_learner=512, minibatch_size=256, num_epochs=1)
           .rl_module(model_config=DefaultModelConfig(fcnet_hiddens=[64, 64],
                                                      vf_share_layers=False)))
    if multi_agent:
        cfg = cfg.multi_agent(policies={"shared"},
                              policy_mapping_fn=lambda agent_id, episode, **kw: "shared")
    return cfg.build_algo()


def sample_rate(algo, timesteps: int, agents_per_step: int, repeats: int = 3) -> float:
    """Agent-steps per second of every env runner sampling ``timesteps`` env steps at once
    (RLlib's exploration path: connectors, module forward, episode bookkeeping); the best of
    ``repeats`` after a warm-up, since the other jobs on the machine only ever slow a run."""
    group = algo.env_runner_group

    def run():
        return group.foreach_env_runner(
            lambda r: r.sample(num_timesteps=timesteps, explore=True), local_env_runner=False)

    run()  # warm-up: compiled kernels, first reset
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        run()
        best = min(best, time.perf_counter() - t0)
    return timesteps * group.num_remote_env_runners() * agents_per_step / best


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="a quarter of the work")
    args = p.parse_args(argv)
    scale = 4 if args.quick else 1
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    from training.train import missing_extra

    missing = missing_extra("rllib")
    if missing:  # one line naming the extra, not an import traceback
        print(f"error: {missing.replace('training with --backend rllib', 'this benchmark')}",
              file=sys.stderr)
        return 2
    import ray
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
    from ray.tune.registry import register_env

    from baselines.evaluate import evaluate
    from envs import rigid_body_sync_v0
    from training.gym_vec import make_gym_vec_env

    print(f"load average before: {_load()} (cpus {os.cpu_count()})")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    E, n = 64, 4

    def one_thread(make):  # in the runner's process: more torch threads thrash on busy cores
        import torch

        torch.set_num_threads(1)
        return make()

    register_env("rbs_vec", lambda c: one_thread(
        lambda: make_gym_vec_env("sync", c["num_envs"] // n, threads=1)))
    register_env("rbs_pz", lambda c: one_thread(
        lambda: ParallelPettingZooEnv(rigid_body_sync_v0.parallel_env("sync"))))
    rows = []
    algo = _ppo("rbs_pz", 1, 1, multi_agent=True)
    pz = sample_rate(algo, 2000 // scale, n)
    algo.stop()
    rows.append(("ParallelPettingZooEnv, 1 env a runner", 1, pz, "1.0x"))
    vec = {}
    for runners in (1, 2):
        algo = _ppo("rbs_vec", runners, E * n, multi_agent=False)
        vec[runners] = sample_rate(algo, 64 * E * n // scale, 1)
        algo.stop()
        rows.append((f"make_gym_vec_env, {E} envs x {n} bodies a runner", runners, vec[runners],
                     f"{vec[runners] / pz:.1f}x"))
    print(f"\nRLlib {ray.__version__} env-runner sampling, scenario sync ({n} bodies), "
          f"explore=True")
    print("| path | env runners | agent-steps/s | vs ParallelPettingZooEnv |")
    print("|---|---:|---:|---:|")
    for name, r, rate, ratio in rows:
        print(f"| {name} | {r} | {rate:,.0f} | {ratio} |")
    print(f"2 vs 1 env runners: {vec[2] / vec[1]:.2f}x")

    seeds = range(16 // scale)
    evaluate("formation_obstacles", "avoidance", range(2), workers=2)  # warm-up of the workers
    t0 = time.perf_counter()
    serial = evaluate("formation_obstacles", "avoidance", seeds)
    walls = {0: time.perf_counter() - t0}
    for w in (1, 2):
        t0 = time.perf_counter()
        res = evaluate("formation_obstacles", "avoidance", seeds, workers=w)
        walls[w] = time.perf_counter() - t0
        assert res.to_json() == serial.to_json(), "parallel evaluation differs from serial"
    print(f"\nevaluate, formation_obstacles / avoidance, {len(seeds)} episodes (results equal "
          f"to serial)")
    print("| workers | episodes/s | vs serial |")
    print("|---|---:|---:|")
    for w, wall in walls.items():
        print(f"| {w or 'serial'} | {len(seeds) / wall:.2f} | {walls[0] / wall:.2f}x |")
    ray.shutdown()
    print(f"\nload average after: {_load()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
