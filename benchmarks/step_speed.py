"""Step time of ``rigid_body_sync_v0`` beside its peers, measured in one run.

Prints, for the ``crowd`` scenario (``n_agents`` override):

- per step, at 10, 100 and 1,000 bodies: the PettingZoo ``ParallelEnv`` step (dicts in and out,
  infos included), the core ``BatchSim.step`` with one env and per env with ``--batch`` envs in
  one call, and the scripted ``avoidance`` policy's ``act``; as ratios to mpe2's
  ``simple_spread`` ParallelEnv step (N = 10; v4, or v3 on older mpe2; the faster of its
  discrete and continuous variants, so the ratio is the conservative one);
- batched: ``--envs`` envs of 10 bodies (collisions on) stepped by one call, on 1 thread and on
  ``NUMBA_NUM_THREADS``, in agent-steps per second, beside VMAS's ``navigation`` and
  ``simple_spread`` (10 agents, CPU, the same number of envs, torch on 1 and on as many threads;
  the best is the ratio's reference), and the batched reset of those envs;
- scaling: one env of 10 to 100,000 bodies, step time per body, with the share of the exact
  ``e_p``/``e_R`` diameters (SPEC 7) and the reset time per body.

Method: ``time.perf_counter``; a warm-up (numba compiles, caches) is excluded; each figure is the
median over ``--repeats`` repeats of the mean step time over a fixed number of steps from a seeded
reset. Actions are uniform in [-1, 1], drawn before timing. A ParallelEnv episode ends at its
first collision: that step is timed, the reset after it is not. The core steps every env each
call (``active`` all true). The machine's load is printed: other jobs move single figures, ratios
measured in the same run move less.

    python benchmarks/step_speed.py            # full run, a few minutes
    python benchmarks/step_speed.py --quick    # under a minute
"""
from __future__ import annotations

import argparse
import os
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


def mpe2_spread():
    """``(module, label)`` of mpe2's ``simple_spread`` (v4, else v3), or ``(None, why not)``."""
    try:
        import mpe2
    except ImportError as err:
        return None, f"mpe2 is not installed ({err}; pip install -e '.[bench]')"
    from importlib import import_module

    version = getattr(mpe2, "__version__", "?")
    for name in ("simple_spread_v4", "simple_spread_v3"):
        try:
            return import_module(f"mpe2.{name}"), f"mpe2 {version} {name}"
        except ImportError as err:
            why = err
    return None, f"mpe2 {version} is installed but ships no simple_spread_v4/v3 ({why})"


def time_mpe2(module, continuous: bool, steps: int, repeats: int) -> float:
    """Seconds per mpe2 ``simple_spread`` ParallelEnv step, N = 10."""
    env = module.parallel_env(N=10, continuous_actions=continuous, max_cycles=10**9)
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


def vmas_available():
    """``None`` if VMAS can be imported, else why not."""
    try:
        import vmas  # noqa: F401
    except ImportError as err:
        return f"vmas is not installed ({err}; pip install -e '.[bench]')"
    return None


def time_vmas(scenario: str, num_envs: int, threads: int, steps: int, repeats: int) -> float:
    """Seconds per VMAS ``env.step`` of ``num_envs`` envs of 10 agents on the CPU, with torch on
    ``threads`` threads (random continuous actions drawn before timing)."""
    import torch
    import vmas

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        env = vmas.make_env(scenario=scenario, num_envs=num_envs, device="cpu",
                            continuous_actions=True, n_agents=10, seed=0)
        torch.manual_seed(0)
        acts = [env.get_random_action(a) for a in env.agents]

        def step():
            env.step(acts)
            return 0.0

        _median_per_step(lambda r: env.reset(), step, 3, 1)  # warm-up
        return _median_per_step(lambda r: env.reset(), step, steps, repeats)
    finally:
        torch.set_num_threads(before)


def crowd_config(n: int):
    """The ``crowd`` preset at ``n`` bodies, with no horizon in the way of a timing."""
    from envs import make_config

    return make_config("crowd", n_agents=n, max_steps=10**9)


def time_parallel_env(n: int, steps: int, repeats: int) -> float:
    """Seconds per ``rigid_body_sync_v0`` ParallelEnv step, ``crowd`` with ``n`` bodies (its
    default of one thread)."""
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


def time_core(n: int, num_envs: int, steps: int, repeats: int, threads: int = 1,
              metrics_every: int = 1) -> float:
    """Seconds per env per ``BatchSim.step`` call, ``crowd`` with ``n`` bodies, every env
    stepped each call (``active`` all true, so envs keep going through collisions)."""
    from envs.core.batch import BatchSim

    sim = BatchSim(crowd_config(n), num_envs, threads=threads, metrics_every=metrics_every)
    rng = np.random.default_rng(0)
    bank = [rng.uniform(-1, 1, (num_envs, n, 6)) for _ in range(4 if n * num_envs > 10**5
                                                                  else 8)]
    active = np.ones(num_envs, dtype=np.bool_)
    k = [0]

    def step():
        sim.step(bank[k[0] % len(bank)], active=active)
        k[0] += 1
        return 0.0

    def restart(r):
        sim.reset(np.random.default_rng(r))

    _median_per_step(restart, step, 2, 1)  # warm-up: numba compiles
    return _median_per_step(restart, step, steps, repeats) / num_envs


def time_reset(n: int, num_envs: int, repeats: int, threads: int = 1) -> float:
    """Seconds per ``BatchSim.reset`` of ``num_envs`` envs of ``n`` bodies, one seeded generator
    per env (as a vector env's auto-reset)."""
    from envs.core.batch import BatchSim, seeded_rng

    sim = BatchSim(crowd_config(n), num_envs, threads=threads)
    sim.reset([seeded_rng(s) for s in range(num_envs)])
    out = []
    for r in range(repeats):
        rngs = [seeded_rng(10**6 * (r + 1) + s) for s in range(num_envs)]
        t0 = time.perf_counter()
        sim.reset(rngs)
        out.append(time.perf_counter() - t0)
    return statistics.median(out)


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


def _load() -> str:
    try:
        one, five, _ = os.getloadavg()
    except OSError:
        return "load unknown"
    return f"load average {one:.2f} (1 min), {five:.2f} (5 min) on {os.cpu_count()} cores"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer steps and repeats")
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 1000],
                    help="body counts of the per-step rows (default 10 100 1000)")
    ap.add_argument("--batch", type=int, default=256, help="envs per batched row of the table")
    ap.add_argument("--envs", type=int, default=1024,
                    help="envs of 10 bodies in the batched section (default 1024; 0 skips it)")
    ap.add_argument("--scale", type=int, nargs="*", default=[10, 100, 1000, 10_000, 100_000],
                    help="body counts of the scaling table (default 10 ... 100000; none skips)")
    ap.add_argument("--repeats", type=int, default=None, help="repeats (median taken)")
    ap.add_argument("--no-peers", "--no-mpe", action="store_true",
                    help="skip mpe2 and VMAS (no ratios)")
    args = ap.parse_args(argv)
    # before any timing: a bad count would fail minutes in, in the middle of a table
    for flag, values, lo in (("--sizes", args.sizes, 2), ("--scale", args.scale, 2),
                             ("--batch", [args.batch], 1), ("--envs", [args.envs], 0),
                             ("--repeats", [] if args.repeats is None else [args.repeats], 1)):
        bad = [v for v in values if v < lo]
        if bad:
            ap.error(f"{flag}: expected integers >= {lo}, got {bad[0]}")
    repeats = args.repeats or (3 if args.quick else 7)
    div = 4 if args.quick else 1
    import numba

    from envs.core.batch import SPLIT_MIN_BODIES

    threads = numba.config.NUMBA_NUM_THREADS
    print(f"machine: {_load()}; NUMBA_NUM_THREADS = {threads}")

    def steps(n):
        """Steps per repeat (the same for every row of one size: same states from reset)."""
        return max(5, (200 if n <= 10 else 50 if n <= 100 else 30) // div)

    ref = None
    if not args.no_peers:
        module, label = mpe2_spread()
        if module is None:
            print(f"{label}: no mpe2 ratios")
        else:
            mpe = {c: time_mpe2(module, c, steps(10), repeats) for c in (False, True)}
            for c, t in mpe.items():
                kind = "continuous" if c else "discrete"
                print(f"{label} N=10 ({kind} actions): {t * 1e6:9.1f} us/step")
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
    for n in args.sizes:
        act = [t for name, m, _, t in rows if m == n and name.startswith("avoidance")]
        env_t = [t for name, m, _, t in rows if m == n and name.startswith("Parallel")]
        if act and env_t:
            checks.append(f"policy act at {n} bodies = {act[0] / env_t[0]:.1f} ParallelEnv steps")

    if args.envs:
        E = args.envs
        k = max(5, 40 // div)
        print(f"\nbatched: {E} envs x 10 bodies (crowd, collisions on), one call a step")
        best = {}
        for th in sorted({1, threads}):
            t = time_core(10, E, k, repeats, threads=th) * E
            best[th] = t
            print(f"  BatchSim.step, {th} thread(s): {t * 1e3:8.2f} ms/step "
                  f"{E * 10 / t / 1e6:8.2f} M agent-steps/s")
        # for the record, not the target: e_p/e_R (SPEC 7) every 10th step only; rewards and
        # episode ends do not depend on them
        t = time_core(10, E, k, repeats, threads=threads, metrics_every=10) * E
        print(f"  BatchSim.step, {threads} thread(s), e_p/e_R every 10th step: {t * 1e3:8.2f} "
              f"ms/step {E * 10 / t / 1e6:8.2f} M agent-steps/s")
        vm = None
        why = None if args.no_peers else vmas_available()
        if args.no_peers or why:
            print(f"  VMAS: {why or 'skipped'}")
        else:
            vm = {}
            for sc in ("navigation", "simple_spread"):
                for th in sorted({1, threads}):
                    t = time_vmas(sc, E, th, max(3, 10 // div), max(1, repeats // 2))
                    vm[(sc, th)] = t
                    print(f"  VMAS {sc}, torch {th} thread(s): {t * 1e3:8.2f} ms/step "
                          f"{E * 10 / t / 1e6:8.3f} M agent-steps/s")
        ours = min(best.values())
        checks.append(f"{E} x 10 bodies >= 10M agent-steps/s: {E * 10 / ours / 1e6:.2f}M "
                      f"({'met' if E * 10 / ours >= 1e7 else 'NOT met'})")
        if vm:
            (sc, th), tv = min(vm.items(), key=lambda kv: kv[1])
            checks.append(f">= 20x VMAS's best ({sc}, {th} thread(s)): {tv / ours:.1f}x "
                          f"({'met' if tv / ours >= 20 else 'NOT met'})")
        tr = time_reset(10, E, repeats, threads=threads)
        print(f"  BatchSim.reset of {E} envs (one generator each): {tr * 1e3:.2f} ms")
        checks.append(f"reset of {E} 10-body envs < 20 ms: {tr * 1e3:.1f} ms "
                      f"({'met' if tr < 0.02 else 'NOT met'})")

    if args.scale:
        print("\nscaling: one env of n bodies (crowd), per body; e_p/e_R = the one-thread "
              "step's share spent on the exact diameters (SPEC 7); from "
              f"{SPLIT_MIN_BODIES} bodies {threads} threads split the bodies between them")
        print(f"{'bodies':>8}{'step ms':>10}{f'{threads} thr ms':>10}{'us/body':>9}{'e_p/e_R':>9}"
              f"{'reset ms':>10}{'us/body':>9}")
        for n in args.scale:
            k = max(2, min(30, 30_000 // n) // div)
            r = max(1, min(repeats, 50_000 // n))
            t1 = time_core(n, 1, k, r)
            tt = time_core(n, 1, k, r, threads=threads) if threads > 1 else t1
            t = min(t1, tt)
            t_no = time_core(n, 1, k, r, metrics_every=10**9)
            tr = time_reset(n, 1, r, threads=threads)
            print(f"{n:>8}{t1 * 1e3:10.3f}{tt * 1e3:10.3f}{t / n * 1e6:9.3f}"
                  f"{max(0.0, 1 - t_no / t1):9.0%}{tr * 1e3:10.2f}{tr / n * 1e6:9.3f}")
            for size, limit in ((1000, 5e-4), (10_000, 5e-3), (100_000, 0.1)):
                if n == size:
                    checks.append(f"{size} bodies < {limit * 1e3:g} ms: {t * 1e3:.2f} ms "
                                  f"({'met' if t < limit else 'NOT met'})")
    print(f"\nmachine after the run: {_load()}")
    if checks:
        print("targets: " + "; ".join(checks))


if __name__ == "__main__":
    main()
