"""Episodes of :func:`baselines.evaluate.evaluate` spread over Ray workers (``workers=N``).

Each worker is a Ray actor holding one env and one policy, built as the serial harness builds
them; it runs one seed per call (:func:`baselines.evaluate.run_episode`), so an episode's numbers
are those of the serial run, bit for bit. Results come back as they finish, at most one seed in
flight per worker, so a lazy seed iterator stays lazy. Ray is imported only here.
"""
from __future__ import annotations


def check_workers(workers, ray_address=None) -> None:
    """``workers``: ``None`` (serial) or an integer >= 1; ``ray_address`` needs ``workers``."""
    if workers is None:
        if ray_address is not None:
            raise ValueError("evaluate: ray_address (--ray-address) needs workers (--workers N)")
        return
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"evaluate: workers (--workers) must be an integer >= 1, got "
                         f"{workers!r}")
    _ray()  # before any output is written: not a run.json left behind by a run that cannot run


def _ray():
    """The ``ray`` module; ``ImportError`` with the install line if it is not installed."""
    try:
        import ray

        ray.init  # noqa: B018  (a folder named ray in the cwd, e.g. Ray's /tmp/ray, is not Ray)
    except (ImportError, AttributeError):
        raise ImportError("Ray is not installed: pip install -e '.[rllib]' (the rllib extra "
                          "brings ray)") from None
    return ray


def connect(ray_address: str | None, num_cpus: int):
    """The ``ray`` module, initialised: the running Ray if there is one, else the cluster at
    ``ray_address``, else a local Ray with ``num_cpus`` CPUs (left running for later calls)."""
    ray = _ray()
    if not ray.is_initialized():
        if ray_address:
            ray.init(address=ray_address)
        else:
            ray.init(num_cpus=num_cpus, include_dashboard=False)
    return ray


def run_seeds(scenario: str, policy, overrides: dict, gains: dict, jobs, workers: int,
              ray_address: str | None = None):
    """Run the episodes ``jobs`` (an iterable of ``(k, seed, keep_poses)``) of ``policy`` on
    ``scenario`` on ``workers`` Ray actors; yields ``(k, seed, EpisodeSeries)`` as each
    finishes."""
    ray = connect(ray_address, workers)
    runner = ray.remote(num_cpus=1)(_EpisodeRunner)
    actors = [runner.remote(scenario, policy, overrides, gains) for _ in range(workers)]
    try:
        idle, inflight, it = list(actors), {}, iter(jobs)
        while True:
            while idle:
                job = next(it, None)
                if job is None:
                    break
                actor = idle.pop()
                inflight[actor.run.remote(*job)] = actor
            if not inflight:
                return
            (ref,), _ = ray.wait(list(inflight), num_returns=1)
            idle.append(inflight.pop(ref))
            yield ray.get(ref)
    finally:
        for actor in actors:
            ray.kill(actor)


class _EpisodeRunner:
    """One worker: the env and policy of the serial harness, one episode per call."""

    def __init__(self, scenario, policy, overrides, gains):
        from envs import rigid_body_sync_v0

        from .evaluate import resolve_policy

        self.env = rigid_body_sync_v0.parallel_env(scenario, **overrides)
        self.policy = resolve_policy(policy, self.env, gains)

    def run(self, k: int, seed: int, keep_poses: bool):
        from .evaluate import run_episode

        return k, seed, run_episode(self.env, self.policy, seed, keep_poses=keep_poses)
