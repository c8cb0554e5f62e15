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
  is the first of the next episode. A restart that finds no valid start (in 1,000 tries, or 21
  that each crowd many bodies: :func:`envs.core.initial.sample_starts`; only a ring start
  crowded past :func:`envs.core.initial.start_always_valid` can) raises
  ``ValueError`` from ``step_wait`` with the step undone: the vec env is as it was before it.
- seeding: env ``e`` draws its starts from its own generator, ``seeded_rng(seed + e)``
  (``seed(s)`` re-seeds at the next ``reset()``), so env ``e``'s first episode starts as
  ``parallel_env(scenario).reset(seed=seed + e)`` does, and each later start continues that
  stream: training is reproducible and independent of ``num_envs`` per env.
- ``action_filter``: an optional ``f(obs (E, n, D), padded actions (E, n, 6)) -> padded
  actions`` applied before the step (a residual policy's base action, a safety filter).
- ``set_options``: the ParallelEnv's reset options (``positions`` (n, 3), ``rotations``
  (n, 3, 3)), used at the next ``reset()`` only, as SB3's vec envs use them.
- ``get_attr``/``set_attr``/``env_method``/``env_is_wrapped``: every slot shares the one batched
  env, so they act on it (``get_attr("config")``); an index outside ``-num_envs .. num_envs - 1``
  raises ``IndexError`` (as ``DummyVecEnv``'s list does). ``set_attr``, and ``env_method`` of a
  method in :data:`WHOLE_BATCH`, act on all slots at once (``indices`` naming fewer is refused:
  ``env_method("reset", indices=[0])`` would reset every env); ``set_attr`` sets only
  :data:`SETTABLE` (``action_filter``):
  every other attribute (``batch_size``, ``n_agents``, ``config``, ``num_envs``, the spaces, ...)
  shapes the batch and is fixed when the vec env is built. ``get_images()`` renders each env
  (``render_mode="rgb_array"``).
- ``threads``: numba threads stepping the batch, 1 by default (as the ParallelEnv's).

Parameter sharing needs one action space: bodies with different constraints (different action
sizes) are refused with an error naming them.
"""
from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from .batch_slots import SETTABLE, BatchSlots, check_seed, set_shared

__all__ = ["SETTABLE", "WHOLE_BATCH", "BatchVecEnv", "make_vec_env"]

#: the methods that change the batch: ``env_method`` calls them only for all slots
WHOLE_BATCH = ("reset", "seed", "set_options", "step", "step_async", "step_wait", "set_attr",
               "close")


_F32_MAX = float(np.finfo(np.float32).max)


class BatchVecEnv(BatchSlots, VecEnv):
    """See the module docstring. ``num_envs`` (SB3's) is the number of slots, ``num_envs * n``;
    ``batch_size`` is the number of simulated envs."""

    def __init__(self, scenario: str = "sync", num_envs: int = 8, seed: int = 0,
                 render_mode: str | None = None, action_filter=None, threads=1,
                 **overrides):
        template = self._init_slots("make_vec_env", scenario, num_envs, seed, render_mode,
                                    action_filter, threads, overrides)
        super().__init__(self.slots, template.observation_space(self.possible_agents[0]),
                         template.action_space(self.possible_agents[0]))
        self.metadata = dict(self.metadata, render_fps=template.metadata["render_fps"])
        self._actions = None

    # ------------------------------------------------------------------ seeding and reset
    def seed(self, seed: int | None = None) -> list:
        """Env ``e`` restarts from ``seeded_rng(seed + e)`` at the next ``reset()``; returns each
        slot's env seed, the Python int ``seed + e`` reset() uses (SB3 convention: a list of
        ``num_envs`` entries)."""
        if seed is None:
            seed = int(np.random.SeedSequence().entropy % 2**32)  # fresh entropy, as SB3 does
        check_seed(seed, "seed")
        seed = int(seed)  # an np.uint64 seed + e would wrap at 2**64; reset's Python sum does not
        self._pending_seed = seed
        return [seed + e for e in range(self.batch_size) for _ in range(self.n_agents)]

    def reset(self) -> np.ndarray:
        """Every env to a new start (see the module docstring's seeding). Options from
        ``set_options`` (the ParallelEnv's ``positions``/``rotations``) are used once, as SB3's
        vec envs use them: a dict gives every env that start; in a list (one per slot), the
        ``n`` slots of env ``e`` must hold one and the same dict (the env has one start)."""
        obs = self._reset_slots(options=self._env_options())
        self._reset_options()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return obs

    def _env_options(self):
        """The options of each simulated env from SB3's per-slot ``_options``, or ``None``."""
        opts, n = self._options, self.n_agents
        if not any(opts):
            return None
        if len(opts) != self.num_envs:
            raise ValueError(f"reset: set_options needs one dict or a list of {self.num_envs} "
                             f"(one per slot), got {len(opts)}")
        per_env = []
        for e in range(self.batch_size):
            block = opts[e * n:(e + 1) * n]
            if any(block) and any(o is not block[0] for o in block[1:]):
                raise ValueError(f"reset: the options of env {e}'s slots {e * n}..{e * n + n - 1} "
                                 f"differ; its bodies share one start, so give its {n} slots one "
                                 f"and the same dict (set_options(dict) gives every env that "
                                 f"start)")
            per_env.append(block[0] or None)
        return per_env

    # ------------------------------------------------------------------ step
    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        if self._actions is None:
            raise ValueError("step_wait: call step_async(actions) first")
        actions, self._actions = self._actions, None
        ended = self._step_slots(actions)
        sim, n = self.sim, self.n_agents
        obs = sim.obs.reshape(self.slots, -1).copy()
        # SB3 keeps rewards in float32: one beyond its range (only near the config's bounds)
        # saturates there instead of becoming inf
        rewards = np.clip(sim.rewards.reshape(self.slots), -_F32_MAX, _F32_MAX).astype(np.float32)
        dones = np.repeat(ended, n)
        infos = [{} for _ in range(self.slots)]
        if ended.any():
            ids = np.flatnonzero(ended)
            elapsed = self._elapsed()
            for e in ids:
                self._finish(int(e), obs, infos, elapsed)
            self._restart(ids)
            for e in ids:
                obs[e * n:(e + 1) * n] = sim.obs[e]
        return obs, rewards, dones, infos

    def _finish(self, e: int, obs, infos, elapsed: float) -> None:
        """Fill the infos of env ``e``'s slots at the end of its episode."""
        truncated, ends = self._slot_infos(e, elapsed)
        for i, end in enumerate(ends):
            s = e * self.n_agents + i
            infos[s] = dict(end, terminal_observation=obs[s].copy())
            infos[s]["TimeLimit.truncated"] = truncated

    # ------------------------------------------------------------------ attributes
    def _get_indices(self, indices, who: str = "indices") -> list:
        """The slots ``indices`` names (``None``: all; an int; or ints), each checked:
        ``IndexError`` naming it unless ``-num_envs <= i < num_envs``."""
        if indices is None:
            return list(range(self.num_envs))
        many = not isinstance(indices, (int, np.integer))
        try:
            given = list(indices) if many else [indices]
        except TypeError:
            given = [indices]
        out = []
        for i in given:
            if isinstance(i, (bool, np.bool_)) or not isinstance(i, (int, np.integer)):
                raise TypeError(f"{who}: indices must be None, an int or ints (slots), got "
                                f"{indices!r}")
            if not -self.num_envs <= i < self.num_envs:
                raise IndexError(f"{who}: index {int(i)} is out of range for num_envs = "
                                 f"{self.num_envs} slots")
            out.append(int(i) % self.num_envs)
        return out

    def get_attr(self, attr_name: str, indices=None) -> list:
        idx = self._get_indices(indices, "get_attr")
        return [getattr(self, attr_name)] * len(idx)

    def set_attr(self, attr_name: str, value, indices=None) -> None:
        """Set ``attr_name`` (one of :data:`SETTABLE`) for every slot (``indices`` all of
        them); any other attribute is refused with ``AttributeError`` naming it."""
        self._all_slots(indices, "set_attr", "set an attribute")
        set_shared(self, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list:
        """``method_name`` of the one batched env, called once, its result for each slot of
        ``indices``; one of :data:`WHOLE_BATCH` only for every slot (for some it would act on
        every env)."""
        if method_name in WHOLE_BATCH:
            idx = self._all_slots(indices, "env_method", f"call {method_name!r}")
        else:
            idx = self._get_indices(indices, "env_method")
        result = getattr(self, method_name)(*method_args, **method_kwargs)
        return [result] * len(idx)

    def _all_slots(self, indices, who: str, what: str) -> list:
        """:meth:`_get_indices`, refused with ``ValueError`` unless it names every slot."""
        idx = self._get_indices(indices, who)
        if sorted(idx) != list(range(self.num_envs)):
            raise ValueError(f"{who}: every slot shares one batched env; {what} for all slots "
                             f"(indices=None), not for {len(idx)} of {self.num_envs}")
        return idx

    def env_is_wrapped(self, wrapper_class, indices=None) -> list:
        """True for SB3's ``Monitor`` only: every ended slot's info carries its ``episode``
        record (so ``evaluate_policy`` counts episodes from them, without its warning)."""
        from stable_baselines3.common.monitor import Monitor

        wrapped = isinstance(wrapper_class, type) and issubclass(Monitor, wrapper_class)
        return [wrapped] * len(self._get_indices(indices, "env_is_wrapped"))

    # ------------------------------------------------------------------ rendering
    def get_images(self) -> list:
        """One RGB frame per simulated env (``render_mode="rgb_array"``)."""
        return self._frames("get_images")

    def close(self) -> None:
        self._close_renderers()


def make_vec_env(scenario: str = "sync", num_envs: int = 8, seed: int = 0,
                 render_mode: str | None = None, action_filter=None, threads=1,
                 **overrides) -> BatchVecEnv:
    """``num_envs`` copies of ``scenario`` (config ``overrides`` applied) as one SB3 ``VecEnv``
    of ``num_envs * n`` slots; see :mod:`training.vec_env`. ``threads``: numba threads stepping
    the batch (1, as the ParallelEnv: beside a learner on the same cores more threads thrash;
    ``None``: ``NUMBA_NUM_THREADS``)."""
    return BatchVecEnv(scenario, num_envs, seed=seed, render_mode=render_mode,
                       action_filter=action_filter, threads=threads, **overrides)
