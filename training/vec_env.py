"""An SB3 ``VecEnv`` over the batched core: every body of every env is one slot.

``make_vec_env(scenario, num_envs, seed=0, **overrides)`` runs ``num_envs`` copies of the
scenario in one :class:`envs.core.batch.BatchSim`; SB3 sees ``num_envs * n`` slots, slot
``e * n + i`` being body ``i`` of env ``e``, all sharing one policy (parameter sharing). One core
call steps every env. Semantics are those of SB3's own vector envs:

- auto-reset: when env ``e`` ends (a collision terminates every body, ``max_steps`` truncates),
  its ``n`` slots report ``done``, their infos carry ``terminal_observation`` and
  ``TimeLimit.truncated`` (True on truncation, so PPO bootstraps the value there), ``episode``
  (``r`` the body's return, ``l`` the length, ``t`` seconds since the vec env was built) and
  ``is_success`` (synchronized at the end without a collision, SPEC 7); slot ``e * n`` also
  carries ``metrics`` (the SPEC 7 figures of the episode, for logging). The returned observation
  is the first of the next episode.
- seeding: env ``e`` draws its starts from its own generator, ``seeded_rng(seed + e)``
  (``seed(s)`` re-seeds at the next ``reset()``), so env ``e``'s first episode starts as
  ``parallel_env(scenario).reset(seed=seed + e)`` does, and each later start continues that
  stream: training is reproducible and independent of ``num_envs`` per env.
- ``action_filter``: an optional ``f(obs (E, n, D), padded actions (E, n, 6)) -> padded
  actions`` applied before the step (a residual policy's base action, a safety filter).
- ``get_attr``/``set_attr``/``env_method``: every slot shares the one batched env, so they act on
  it (``get_attr("config")``); ``get_images()`` renders each env (``render_mode="rgb_array"``).

Parameter sharing needs one action space: bodies with different constraints (different action
sizes) are refused with an error naming them.
"""
from __future__ import annotations

import time

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from envs.core.batch import BatchSim, seeded_rng
from envs.rigid_body_sync import raw_env


class BatchVecEnv(VecEnv):
    """See the module docstring. ``num_envs`` (SB3's) is the number of slots, ``num_envs * n``;
    ``batch_size`` is the number of simulated envs."""

    def __init__(self, scenario: str = "sync", num_envs: int = 8, seed: int = 0,
                 render_mode: str | None = None, action_filter=None, threads=None,
                 **overrides):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) \
                or num_envs < 1:
            raise ValueError(f"make_vec_env: num_envs must be an integer >= 1, got {num_envs!r}")
        _check_seed(seed)
        # the ParallelEnv is the one home of the spaces (bounds) and of the config's validation
        template = raw_env(scenario, render_mode=render_mode, **overrides)
        self.config = cfg = template.config
        self.scenario = scenario
        sizes = template.action_model.sizes
        if len(set(sizes.tolist())) > 1:
            raise ValueError(
                f"make_vec_env: parameter sharing needs one action space, but the bodies' action "
                f"sizes differ ({dict(zip(template.possible_agents, sizes.tolist()))}, from "
                f"constraints m = {cfg.constraints.tolist()}); give every body the same "
                f"constraints, or use the ParallelEnv with one policy per action size")
        self.n_agents = n = cfg.n_agents
        self.batch_size = E = int(num_envs)
        self.action_size = int(sizes[0])
        self.possible_agents = list(template.possible_agents)
        self.render_mode = render_mode
        self.sim = BatchSim(cfg, num_envs=E, threads=threads)
        self.obs_layout = self.sim.layout
        self.action_model = self.sim.action_model
        super().__init__(E * n, template.observation_space(self.possible_agents[0]),
                         template.action_space(self.possible_agents[0]))
        self._base_seed = int(seed)
        self._rngs = [seeded_rng(self._base_seed + e) for e in range(E)]
        self._pending_seed = None
        self.action_filter = action_filter
        self._padded = np.zeros((E, n, 6))
        self._actions = None
        self._returns = np.zeros(E * n)
        self._min_clear = np.full(E, np.inf)
        self._first_sync = np.full(E, -1, dtype=np.int64)
        self._t0 = time.time()
        self._renderers = None
        self._started = False

    # ------------------------------------------------------------------ seeding and reset
    def seed(self, seed: int | None = None) -> list:
        """Env ``e`` restarts from ``seeded_rng(seed + e)`` at the next ``reset()``; returns each
        slot's env seed (SB3 convention: a list of ``num_envs`` entries)."""
        if seed is None:
            seed = int(np.random.SeedSequence().entropy % 2**32)  # fresh entropy, as SB3 does
        _check_seed(seed)
        self._pending_seed = int(seed)
        return [seed + e for e in range(self.batch_size) for _ in range(self.n_agents)]

    def reset(self) -> np.ndarray:
        if self._pending_seed is not None:
            self._base_seed = self._pending_seed
            self._rngs = [seeded_rng(self._base_seed + e) for e in range(self.batch_size)]
            self._pending_seed = None
        self.sim.reset(self._rngs)
        self._returns[:] = 0.0
        self._min_clear[:] = self.sim.clearance.min(axis=1)
        self._first_sync[:] = np.where(self.sim.synchronized, 0, -1)
        self._started = True
        self.reset_infos = [{} for _ in range(self.num_envs)]
        if self._renderers is not None:
            for e, r in enumerate(self._renderers):
                r.reset(self.sim.p[e])
        return self.sim.obs.reshape(self.num_envs, -1).copy()

    # ------------------------------------------------------------------ step
    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        if not self._started:
            raise ValueError("step: call reset() before the first step")
        E, n, k = self.batch_size, self.n_agents, self.action_size
        a = np.asarray(self._actions)
        if a.shape != (E * n, k) or a.dtype.kind not in "fiu":
            raise ValueError(f"step: actions must be real numbers of shape ({E * n}, {k}) (one row "
                             f"per slot e * n + i), got {a.dtype} {a.shape}")
        if not np.isfinite(a).all():
            slot = int(np.flatnonzero(~np.isfinite(a).all(axis=1))[0])
            raise ValueError(f"step: action of slot {slot} (env {slot // n}, "
                             f"{self.possible_agents[slot % n]}) must be finite, got "
                             f"{a[slot].tolist()}")
        self._padded[:, :, :k] = a.reshape(E, n, k)
        sim = self.sim
        padded = self._padded
        if self.action_filter is not None:  # residual or safety map, from what the bodies saw
            padded = self.action_filter(sim.obs, padded)
        sim.step(padded)
        obs = sim.obs.reshape(E * n, -1).copy()
        rewards = sim.rewards.reshape(E * n).astype(np.float32)
        self._returns += sim.rewards.reshape(E * n)
        self._min_clear = np.minimum(self._min_clear, sim.clearance.min(axis=1))
        synced = sim.synchronized
        self._first_sync = np.where((self._first_sync < 0) & synced, sim.t, self._first_sync)
        ended = sim.terminated | sim.truncated
        dones = np.repeat(ended, n)
        infos = [{} for _ in range(E * n)]
        if ended.any():
            ids = np.flatnonzero(ended)
            elapsed = round(time.time() - self._t0, 6)
            for e in ids:
                self._finish(int(e), obs, infos, bool(synced[e]), elapsed)
            sim.reset([self._rngs[e] for e in ids], env_ids=ids)
            for e in ids:
                obs[e * n:(e + 1) * n] = sim.obs[e]
                self._returns[e * n:(e + 1) * n] = 0.0
                self._min_clear[e] = sim.clearance[e].min()
                self._first_sync[e] = 0 if sim.synchronized[e] else -1
                if self._renderers is not None:
                    self._renderers[e].reset(sim.p[e])
        return obs, rewards, dones, infos

    def _finish(self, e: int, obs, infos, synced: bool, elapsed: float) -> None:
        """Fill the infos of env ``e``'s slots at the end of its episode."""
        sim, cfg, n = self.sim, self.config, self.n_agents
        truncated = bool(sim.truncated[e] and not sim.terminated[e])
        success = synced and sim.collisions[e] == 0
        length = int(sim.t[e])
        first = int(self._first_sync[e])
        metrics = {"success": float(success), "e_p": float(sim.e_p[e]),
                   "e_R": float(sim.e_R[e]), "collided": float(sim.collisions[e] > 0),
                   "min_clearance": float(self._min_clear[e]), "length": length,
                   "first_sync_time": first * cfg.dt if first >= 0 else float("nan")}
        for i in range(n):
            s = e * n + i
            info = infos[s]
            info["terminal_observation"] = obs[s].copy()
            info["TimeLimit.truncated"] = truncated
            info["episode"] = {"r": float(self._returns[s]), "l": length, "t": elapsed}
            info["is_success"] = success
        infos[e * n]["metrics"] = metrics

    # ------------------------------------------------------------------ attributes
    def get_attr(self, attr_name: str, indices=None) -> list:
        idx = list(self._get_indices(indices))
        return [getattr(self, attr_name)] * len(idx)

    def set_attr(self, attr_name: str, value, indices=None) -> None:
        idx = list(self._get_indices(indices))
        if sorted(idx) != list(range(self.num_envs)):
            raise ValueError("set_attr: every slot shares one batched env; set an attribute for "
                             "all slots (indices=None)")
        if attr_name.startswith("_") or not hasattr(self, attr_name):
            raise AttributeError(f"set_attr: {type(self).__name__} has no public attribute "
                                 f"{attr_name!r}")
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list:
        idx = list(self._get_indices(indices))
        result = getattr(self, method_name)(*method_args, **method_kwargs)
        return [result] * len(idx)

    def env_is_wrapped(self, wrapper_class, indices=None) -> list:
        return [False] * len(list(self._get_indices(indices)))

    # ------------------------------------------------------------------ rendering
    def get_images(self) -> list:
        """One RGB frame per simulated env (``render_mode="rgb_array"``)."""
        if self.render_mode != "rgb_array":
            raise ValueError(f"get_images: needs render_mode='rgb_array', this vec env has "
                             f"{self.render_mode!r}")
        if self._renderers is None:
            from envs.render import Renderer  # matplotlib only when rendering

            self._renderers = [Renderer(self.config, self.sim.p[e])
                               for e in range(self.batch_size)]
        return [r.rgb(self.sim.p[e], self.sim.R[e], step=int(self.sim.t[e]))
                for e, r in enumerate(self._renderers)]

    def close(self) -> None:
        if self._renderers is not None:
            for r in self._renderers:
                r.close()
            self._renderers = None


def _check_seed(seed) -> None:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"make_vec_env: seed must be an integer >= 0, got {seed!r}")


def make_vec_env(scenario: str = "sync", num_envs: int = 8, seed: int = 0,
                 render_mode: str | None = None, action_filter=None, threads=None,
                 **overrides) -> BatchVecEnv:
    """``num_envs`` copies of ``scenario`` (config ``overrides`` applied) as one SB3 ``VecEnv``
    of ``num_envs * n`` slots; see :mod:`training.vec_env`. ``threads``: numba threads stepping
    the batch (``BatchSim``'s default: ``NUMBA_NUM_THREADS``)."""
    return BatchVecEnv(scenario, num_envs, seed=seed, render_mode=render_mode,
                       action_filter=action_filter, threads=threads, **overrides)
