"""Step time of ``rigid_body_sync_v0`` next to mpe2's ``simple_spread_v3`` (N = 10), in one run.

Prints, for the ``crowd`` scenario at 10, 100 and 1,000 bodies (``n_agents`` override):

- the PettingZoo ``ParallelEnv`` step (dicts in and out, infos included), through
  ``rigid_body_sync_v0.parallel_env``;
- the core ``BatchSim.step`` with one env, and per env with ``--batch`` envs stepped in one call
  (as an SB3 vector env does);
- the scripted ``avoidance`` policy's ``act`` (SPEC 5.4) on one step's observations, also as a
  multiple of the ParallelEnv step;

each as microseconds a step and as a ratio to mpe2's ParallelEnv step measured in the same run
(the faster of its discrete and continuous variants, so the ratio is the conservative one).

Method: ``time.perf_counter``; a warm-up (numba compiles, caches) is excluded; each figure is the
median over ``--repeats`` repeats of the mean step time over a fixed number of steps from a seeded
reset (the same number for every row of one body count, so rows see the same kind of states: a
dense start whose attitudes spread under random actions). Actions are uniform in [-1, 1], drawn
before timing. A ParallelEnv episode ends at its first collision: that step is timed, the reset
after it is not. The core steps every env each call (``active`` all true).

    python benchmarks/step_speed.py            # full run, under a minute
    python benchmarks/step_speed.py --quick    # a few seconds
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np


def _median_per_step(restart, step, steps: int, repeats: int) -> float:
    """Median over ``repeats`` of the mean seconds per ``step()`` over ``steps`` calls, each repeat
    from ``restart(k)``; ``step()`` returns the seconds it spent resetting, which are excluded."""
    out = []
    for k in range(repeats):
        restart(k)
        excluded = 0.0
        t0 = time.perf_counter()
        for _ in range(steps):
            excluded += step()
        out.append((time.perf_counter() - t0 - excluded) / steps)
    return statistics.median(out)


def time_mpe2(continuous: bool, steps: int, repeats: int):
    """Seconds per ``simple_spread_v3`` ParallelEnv step, N = 10; ``None`` without mpe2."""
    try:
        from mpe2 import simple_spread_v3
    except ImportError:
        return None
    env = simple_spread_v3.parallel_env(N=10, continuous_actions=continuous, max_cycles=10**9)
    env.reset(seed=0)
    for i, a in enumerate(env.agents):
        env.action_space(a).seed(i)
    bank = [{a: env.action_space(a).sample() for a in env.agents} for _ in range(64)]
    k = [0]

    def step():
        env.step(bank[k[0] % 64])
        k[0] += 1
        return 0.0

    _median_per_step(lambda r: env.reset(seed=r), step, 10, 1)  # warm-up
    t = _median_per_step(lambda r: env.reset(seed=r), step, steps, repeats)
    env.close()
    return t


def time_parallel_env(n: int, steps: int, repeats: int) -> float:
    """Seconds per ``rigid_body_sync_v0`` ParallelEnv step, ``crowd`` with ``n`` bodies."""
    from envs import rigid_body_sync_v0

    env = rigid_body_sync_v0.parallel_env("crowd", n_agents=n, max_steps=10**9)
    rng = np.random.default_rng(0)
    agents = list(env.possible_agents)
    sizes = [env.action_space(a).shape[0] for a in agents]
    bank = [{a: rng.uniform(-1, 1, s).astype(np.float32) for a, s in zip(agents, sizes)}
            for _ in range(64)]
    k = [0]

    def step():
        env.step(bank[k[0] % 64])
        k[0] += 1
        if env.agents:
            return 0.0
        t0 = time.perf_counter()  # the episode ended at a collision
        env.reset()
        return time.perf_counter() - t0

    _median_per_step(lambda r: env.reset(seed=r), step, 3, 1)  # warm-up: numba compiles
    return _median_per_step(lambda r: env.reset(seed=r), step, steps, repeats)


def time_core(n: int, num_envs: int, steps: int, repeats: int) -> float:
    """Seconds per env per ``BatchSim.step`` call, ``crowd`` with ``n`` bodies, every env
    stepped each call (``active`` all true, so envs keep going through collisions)."""
    from envs import make_config
    from envs.core.batch import BatchSim

    sim = BatchSim(make_config("crowd", n_agents=n, max_steps=10**9), num_envs)
    rng = np.random.default_rng(0)
    bank = [rng.uniform(-1, 1, (num_envs, n, 6)) for _ in range(8)]
    active = np.ones(num_envs, dtype=np.bool_)
    k = [0]

    def step():
        sim.step(bank[k[0] % 8], active=active)
        k[0] += 1
        return 0.0

    def restart(r):
        sim.reset(np.random.default_rng(r))

    _median_per_step(restart, step, 3, 1)  # warm-up: numba compiles
    return _median_per_step(restart, step, steps, repeats) / num_envs


def time_policy(n: int, steps: int, repeats: int) -> float:
    """Seconds per ``avoidance`` policy ``act`` on a ParallelEnv step's observations (issue 3:
    a policy must cost no more than a few env steps), ``crowd`` with ``n`` bodies."""
    import baselines
    from envs import rigid_body_sync_v0

    env = rigid_body_sync_v0.parallel_env("crowd", n_agents=n, max_steps=10**9)
    policy = baselines.make("avoidance", env)
    state = {}

    def restart(r):
        state["obs"], state["infos"] = env.reset(seed=r)

    def step():
        policy.act(state["obs"], state["infos"])
        return 0.0

    _median_per_step(restart, step, 3, 1)
    return _median_per_step(restart, step, steps, repeats)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer steps and repeats (seconds)")
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 1000],
                    help="body counts of the crowd scenario (default 10 100 1000)")
    ap.add_argument("--batch", type=int, default=256, help="envs per batched core call")
    ap.add_argument("--repeats", type=int, default=None, help="repeats (median taken)")
    ap.add_argument("--no-mpe", action="store_true", help="skip mpe2 (no ratios)")
    args = ap.parse_args(argv)
    repeats = args.repeats or (3 if args.quick else 7)
    div = 4 if args.quick else 1

    def steps(n):
        """Steps per repeat (the same for every row of one size: same states from reset)."""
        return max(5, (200 if n <= 10 else 50 if n <= 100 else 30) // div)

    ref = None
    if not args.no_mpe:
        mpe = {c: time_mpe2(c, steps(10), repeats) for c in (False, True)}
        if mpe[False] is None:
            print("mpe2 not installed (pip install mpe2): no ratios")
        else:
            for c, t in mpe.items():
                kind = "continuous" if c else "discrete"
                print(f"mpe2 simple_spread_v3 N=10 ({kind} actions): {t * 1e6:9.1f} us/step")
            ref = min(mpe.values())
    rows = []
    for n in args.sizes:
        rows.append(("ParallelEnv step (dicts)", n, 1, time_parallel_env(n, steps(n), repeats)))
        rows.append(("BatchSim.step", n, 1, time_core(n, 1, steps(n), repeats)))
        rows.append(("avoidance policy act", n, 1, time_policy(n, steps(n), repeats)))
        if args.batch > 1 and n * args.batch <= 64_000:
            rows.append(("BatchSim.step batched", n, args.batch,
                         time_core(n, args.batch, steps(n), repeats)))
    print(f"\n{'crowd scenario':<26}{'bodies':>7}{'envs':>6}{'us/step/env':>13}"
          f"{'x faster than mpe2 N=10':>26}")
    for name, n, e, t in rows:
        ratio = f"{ref / t:24.1f}x" if ref else f"{'-':>25}"
        print(f"{name:<26}{n:>7}{e:>6}{t * 1e6:13.2f}{ratio}")
    checks = []
    if ref:
        pe10 = [t for name, n, _, t in rows if n == 10 and name.startswith("Parallel")]
        if pe10:
            checks.append(f"ParallelEnv at 10 bodies >= 50x mpe2: {ref / pe10[0]:.1f}x "
                          f"({'met' if ref / pe10[0] >= 50 else 'NOT met'})")
    core1k = [t for name, n, e, t in rows if n == 1000 and name == "BatchSim.step"]
    if core1k:
        checks.append(f"BatchSim.step at 1000 bodies < 2 ms: {core1k[0] * 1e3:.2f} ms "
                      f"({'met' if core1k[0] < 2e-3 else 'NOT met'})")
    for n in args.sizes:
        act = [t for name, m, _, t in rows if m == n and name.startswith("avoidance")]
        env_t = [t for name, m, _, t in rows if m == n and name.startswith("Parallel")]
        if act and env_t:
            checks.append(f"policy act at {n} bodies = {act[0] / env_t[0]:.1f} ParallelEnv steps")
    if checks:
        print("\ntargets: " + "; ".join(checks))


if __name__ == "__main__":
    main()
