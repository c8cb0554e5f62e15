"""The core step of this tree against another git revision's, timed in one process.

Both versions of ``envs/core`` step the same config from the same seeded resets with the same
actions, alternately (the order swapped every round), so the noise of a shared machine moves both
alike: what benchmarks/README.md quotes as "alternated in one process". Prints each version's
min and median seconds per ``BatchSim.step`` call, their ratios, and whether the two ended in the
same state bit for bit. The revision's ``envs/core`` is extracted with ``git archive`` into a
temporary folder and imported as the package ``core_other`` (its modules import one another
relatively); the config comes from this tree's ``envs``. The first run of a revision compiles
its kernels.

    python benchmarks/core_ab.py HEAD~1        # crowd, 1,024 envs x 10 bodies, one thread
    python benchmarks/core_ab.py HEAD~3 --bodies 1000 --envs 1 --threads 2
"""
from __future__ import annotations

import argparse
import importlib
import os
import re
import shutil
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGE = "core_other"


def load_revision(rev: str):
    """``envs/core`` of git revision ``rev`` as the package :data:`PACKAGE` (its ``batch``
    module) and the commit's sha; ``ValueError`` if ``rev`` names no commit. Extracted once per
    commit into the temporary folder ``rigid-body-sync-core-ab/<sha>``, whose files keep the
    commit's times, so numba's cache serves later runs."""
    try:
        sha = subprocess.run(["git", "-C", ROOT, "rev-parse", "--verify", "--quiet",
                              f"{rev}^{{commit}}"], capture_output=True, text=True,
                             check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        raise ValueError(f"{rev!r} names no commit of the repository at {ROOT}") from None
    if not re.fullmatch(r"[0-9a-f]{40}", sha):
        raise ValueError(f"git gave {sha!r} for {rev!r}, not a commit's sha")
    if PACKAGE in sys.modules:
        raise RuntimeError(f"{PACKAGE} is already imported in this process")
    base = os.path.join(tempfile.gettempdir(), "rigid-body-sync-core-ab")
    folder = os.path.join(base, sha)
    if not os.path.isdir(os.path.join(folder, PACKAGE)):
        os.makedirs(base, exist_ok=True)
        part = tempfile.mkdtemp(prefix=f"{sha}.", dir=base)
        archive = os.path.join(part, "core.tar")
        subprocess.run(["git", "-C", ROOT, "archive", "--format=tar", "-o", archive, sha,
                        "envs/core"], check=True)
        with tarfile.open(archive) as tar:
            try:
                tar.extractall(part, filter="data")
            except TypeError:  # Python before 3.10.12 / 3.11.4; the archive is git's own
                tar.extractall(part)
        os.rename(os.path.join(part, "envs", "core"), os.path.join(part, PACKAGE))
        try:
            os.rename(part, folder)  # whole or not at all; another run may have been first
        except OSError:
            shutil.rmtree(part, ignore_errors=True)
    sys.path.insert(0, folder)
    return importlib.import_module(f"{PACKAGE}.batch"), sha


def compare(other, cfg, num_envs: int, threads: int, metrics_every: int, rounds: int):
    """Seconds per step of this tree's ``BatchSim`` and ``other``'s, ``rounds`` timings each;
    returns ``(times, same)``, ``times`` a dict of lists, ``same`` whether the final states
    agree bit for bit."""
    from envs.core.batch import BatchSim

    sims = {"this tree": BatchSim(cfg, num_envs, threads=threads, metrics_every=metrics_every),
            "revision": other.BatchSim(cfg, num_envs, threads=threads,
                                       metrics_every=metrics_every)}
    n = cfg.n_agents
    rng = np.random.default_rng(0)
    amp = 1.0 if n <= 10 else 0.1  # full-range actions spread a large crowd's attitudes (e_R)
    bank = [amp * rng.uniform(-1, 1, (num_envs, n, 6)) for _ in range(8)]
    active = np.ones(num_envs, dtype=np.bool_)
    steps = max(5, 100 * 10_240 // (num_envs * n))
    # one thread: the process's CPU time, which another job's slice of the core does not add to
    clock = time.process_time if threads == 1 else time.perf_counter
    for sim in sims.values():  # compiles (or loads) each version's kernels
        sim.reset(np.random.default_rng(1))
        for k in range(3):
            sim.step(bank[k % 8], active=active)
    times = {k: [] for k in sims}
    for r in range(rounds):
        order = list(sims.items())
        for name, sim in (order if r % 2 == 0 else order[::-1]):
            sim.reset(np.random.default_rng(100 + r))
            t0 = clock()
            for k in range(steps):
                sim.step(bank[k % 8], active=active)
            times[name].append((clock() - t0) / steps)
    a, b = sims.values()
    same = all(np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True)
               for f in ("p", "R", "obs", "V", "clearance", "hit", "e_p", "e_R", "rewards", "t",
                         "collisions", "terminated", "truncated"))
    return times, same


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("rev", help="the git revision to time against (e.g. HEAD~1, a tag, a sha)")
    ap.add_argument("--bodies", type=int, default=10, help="crowd bodies an env (default 10)")
    ap.add_argument("--envs", type=int, default=1024, help="envs a call (default 1024)")
    ap.add_argument("--threads", type=int, default=1, help="numba threads (default 1)")
    ap.add_argument("--metrics-every", type=int, default=1, help="BatchSim's metrics_every")
    ap.add_argument("--rounds", type=int, default=8, help="timings of each version (default 8)")
    args = ap.parse_args(argv)
    for name in ("bodies", "envs", "threads", "metrics_every", "rounds"):
        if getattr(args, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be at least 1")
    sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
    sys.path.insert(0, ROOT)
    from step_speed import crowd_config

    try:
        other, sha = load_revision(args.rev)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"this tree against {args.rev} ({sha[:10]}): crowd, {args.envs} env(s) x "
          f"{args.bodies} bodies, {args.threads} thread(s), metrics_every "
          f"{args.metrics_every}; compiling both versions if not cached ...", flush=True)
    times, same = compare(other, crowd_config(args.bodies), args.envs, args.threads,
                          args.metrics_every, args.rounds)
    for name, ts in times.items():
        print(f"  {name:10s} min {min(ts) * 1e3:9.3f} ms   median "
              f"{statistics.median(ts) * 1e3:9.3f} ms a step")
    new, old = times.values()
    print(f"  this tree / revision: {min(new) / min(old):.3f} (min), "
          f"{statistics.median(new) / statistics.median(old):.3f} (median)")
    # each round times both back to back: the ratio within a round drifts less with the host
    # than either version's times across rounds
    paired = sorted(x / y for x, y in zip(new, old))
    if len(paired) >= 4:
        q1, q2, q3 = statistics.quantiles(paired, n=4)
        print(f"  per round, this tree / revision: median {q2:.3f}, quartiles {q1:.3f}-{q3:.3f}")
    print(f"  final states identical bit for bit: {'yes' if same else 'NO'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
