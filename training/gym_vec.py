"""A Gymnasium ``VectorEnv`` over the batched core: every body of every env is one slot.

``make_gym_vec_env(scenario, num_envs, seed=0, **overrides)`` runs ``num_envs`` copies of the
scenario in one :class:`envs.core.batch.BatchSim` and shows ``num_envs * n`` slots, slot
``e * n + i`` being body ``i`` of env ``e`` (one shared policy: parameter sharing), exactly as
:mod:`training.vec_env` (the SB3 one; both build on :mod:`training.batch_slots`). One core call
steps every env. Registered as :data:`ENV_ID`, so ``gymnasium.make_vec(ENV_ID,
num_envs=E * n, scenario=..., **overrides)`` builds the same env as ``make_gym_vec_env(scenario,
E)`` (Gymnasium counts slots; a ``num_envs`` that is not a multiple of ``n`` is refused).

- seeding: ``reset(seed=s)`` restarts env ``e`` from ``seeded_rng(s + e)`` (Gymnasium's ``seed +
  i`` convention, and the SB3 vec env's), ``reset()`` without a seed continues each env's
  stream; the constructor's ``seed`` is the stream before any seeded reset.
- auto-reset (``autoreset_mode``, a ``gymnasium.vector.AutoresetMode`` or its value): when env
  ``e`` ends (a collision terminates every body,
  ``max_steps`` truncates; a collision at the time limit is a termination), its ``n`` slots
  report it together. ``NEXT_STEP`` (Gymnasium's default, what RLlib's env runners need): the
  next ``step`` ignores those slots' actions and returns the next start with reward 0.
  ``SAME_STEP`` (the SB3 vec env's): the returned observation is already the next start;
  ``infos["final_obs"]`` (an object array, ``None`` elsewhere) holds each ended slot's last one and
  ``infos["final_info"]`` its step info (the episode infos below), batched as Gymnasium's
  ``SyncVectorEnv`` does (``VectorEnv._add_info``, with ``_final_obs`` / ``_final_info`` masks).
  Either way the starts are the same: each env's next draw from its own stream. A restart that
  finds no valid start (in 1,000 tries, or 21 that each crowd many bodies; only a ring start
  crowded past :func:`envs.core.initial.start_always_valid` can) raises ``ValueError`` from
  ``step`` with the step undone: the vec env is as it was before it.
- episode infos, in the step where env ``e`` ends (batched by ``VectorEnv._add_info``, its
  ``_key`` masks marking the slots):
  ``episode`` (``r`` the body's return, ``l`` the length, ``t`` the episode's seconds, as
  Gymnasium's ``RecordEpisodeStatistics`` gives them, so that wrapper is not needed: stacked on
  top, it finds the key taken and raises at the first episode end unless given another
  ``stats_key``), ``is_success``
  (synchronized at the end without a collision, SPEC 7), and on slot ``e * n`` ``metrics`` (the
  SPEC 7 figures of the episode).
- ``action_filter``: an optional ``f(obs (E, n, D), padded actions (E, n, 6)) -> padded
  actions`` applied before the step (a residual policy's base action, a safety filter).
- ``reset(options=...)``: the ParallelEnv's reset options (``positions`` (n, 3), ``rotations``
  (n, 3, 3)), the same start for every env, as ``SyncVectorEnv`` hands one ``options`` to each.
- ``call``/``get_attr``/``set_attr``, as ``SyncVectorEnv``'s, on the one batched env every slot
  shares: a method is called once and its result given for each slot; ``set_attr`` sets only
  ``action_filter``, one value for all slots.
- ``threads``: numba threads stepping the batch, 1 by default (as the ParallelEnv's).

Bodies with different constraints (different action sizes) are refused with an error naming them.
"""
from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.vector.utils import batch_space

from .batch_slots import BatchSlots, check_seed, set_shared

#: the Gymnasium id that ``gymnasium.make_vec`` builds (registered on import of ``training``'s
#: ``make_gym_vec_env``, or of this module)
ENV_ID = "RigidBodySync-v0"

try:
    from gymnasium.vector import AutoresetMode
except ImportError:  # the vector API this module speaks is Gymnasium 1.1's
    raise ImportError(f"training.gym_vec needs gymnasium >= 1.1 (AutoresetMode), this is "
                      f"{gym.__version__}") from None

_MODES = (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP)


class GymVecEnv(BatchSlots, gym.vector.VectorEnv):
    """See the module docstring. ``num_envs`` (Gymnasium's) is the number of slots,
    ``batch_size * n_agents``; ``batch_size`` is the number of simulated envs."""

    def __init__(self, scenario: str = "sync", num_envs: int = 8, seed: int = 0,
                 render_mode: str | None = None, action_filter=None, threads=1,
                 autoreset_mode=AutoresetMode.NEXT_STEP, **overrides):
        mode = next((m for m in _MODES if autoreset_mode in (m, m.value)), None)
        if mode is None:
            raise ValueError(f"make_gym_vec_env: autoreset_mode must be one of "
                             f"{[m.value for m in _MODES]} (gymnasium.vector.AutoresetMode), got "
                             f"{autoreset_mode!r}")
        template = self._init_slots("make_gym_vec_env", scenario, num_envs, seed, render_mode,
                                    action_filter, threads, overrides)
        self.autoreset_mode = mode
        self.num_envs = self.slots
        self.single_observation_space = template.observation_space(self.possible_agents[0])
        self.single_action_space = template.action_space(self.possible_agents[0])
        self.observation_space = batch_space(self.single_observation_space, self.slots)
        self.action_space = batch_space(self.single_action_space, self.slots)
        self.metadata = {"render_modes": ["rgb_array"], "autoreset_mode": mode,
                         "render_fps": template.metadata["render_fps"]}
        self._waiting = np.zeros(self.batch_size, dtype=np.bool_)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """All envs to a new start: env ``e`` from ``seeded_rng(seed + e)``, or continuing its
        stream without ``seed``; ``options`` (a dict) gives every env its poses. Returns
        ``(observations (slots, D), {})``."""
        if seed is not None:
            if isinstance(seed, (list, tuple, np.ndarray)):
                raise ValueError(f"reset: seed must be None or one integer >= 0 (env e starts "
                                 f"from seed + e); a list of seeds is not supported, got "
                                 f"{seed!r}")
            check_seed(seed, "reset")
        if options is not None and not isinstance(options, dict):
            raise ValueError(f"reset: options must be a dict (the same start for every env), "
                             f"got {type(options).__name__}")
        obs = self._reset_slots(None if seed is None else int(seed), options)
        if seed is not None:  # the base class's np_random follows the same seed
            super().reset(seed=int(seed))
        self._waiting[:] = False
        return obs, {}

    def call(self, name: str, *args, **kwargs) -> tuple:
        """``name`` of the one batched env every slot shares, called once if callable; its
        result (or value) for each slot."""
        value = getattr(self, name)
        return (value(*args, **kwargs) if callable(value) else value,) * self.num_envs

    def get_attr(self, name: str) -> tuple:
        """The attribute ``name`` of the batched env, for each slot."""
        return (getattr(self, name),) * self.num_envs

    def set_attr(self, name: str, values) -> None:
        """Set ``name`` (only ``action_filter``) for every slot: one value, or a list or tuple
        of ``num_envs`` that are one and the same (every slot shares the batched env)."""
        if isinstance(values, (list, tuple)):
            if len(values) != self.num_envs or any(v is not values[0] for v in values):
                raise ValueError(f"set_attr: every slot shares one batched env; give one value, "
                                 f"or {self.num_envs} that are the same object, got "
                                 f"{len(values)} values")
            values = values[0]
        set_shared(self, name, values)

    def step(self, actions):
        ended = self._step_slots(actions)
        sim, n = self.sim, self.n_agents
        if self._waiting.any():  # next_step: last step's ended envs start over now
            self._restart(np.flatnonzero(self._waiting))
        obs = sim.obs.reshape(self.slots, -1).copy()
        rewards = sim.rewards.reshape(self.slots).copy()
        rewards[np.repeat(self._waiting, n)] = 0.0
        self._waiting[:] = False
        terminated = np.repeat(ended & sim.terminated, n)
        truncated = np.repeat(ended & ~sim.terminated, n)
        infos = {}
        if ended.any():
            ids = np.flatnonzero(ended)
            ends = [(int(e) * n + i, info) for e in ids for i, info in
                    enumerate(self._slot_infos(int(e), self._episode_seconds(int(e)))[1])]
            for s, info in ends:  # Gymnasium's own batching, so masks and dtypes are its
                infos = self._add_info(infos, info, s)
            if self.autoreset_mode == AutoresetMode.SAME_STEP:
                for s, info in ends:  # what SyncVectorEnv adds for an env that ended
                    infos = self._add_info(infos, {"final_obs": obs[s].copy(),
                                                   "final_info": info}, s)
                self._restart(ids)
                for e in ids:
                    obs[e * n:(e + 1) * n] = sim.obs[e]
            else:
                self._waiting[ids] = True
        return obs, rewards, terminated, truncated, infos

    def render(self):
        """One RGB frame per simulated env (a tuple; ``render_mode="rgb_array"``)."""
        return tuple(self._frames("render"))

    def close_extras(self, **kwargs) -> None:
        self._close_renderers()


def make_gym_vec_env(scenario: str = "sync", num_envs: int = 8, seed: int = 0,
                     render_mode: str | None = None, action_filter=None, threads=1,
                     autoreset_mode=AutoresetMode.NEXT_STEP, **overrides) -> GymVecEnv:
    """``num_envs`` copies of ``scenario`` (config ``overrides`` applied) as one Gymnasium
    ``VectorEnv`` of ``num_envs * n`` slots; see :mod:`training.gym_vec`. ``threads``: numba
    threads stepping the batch (1, as the ParallelEnv: beside a learner on the same cores more
    threads thrash; ``None``: ``NUMBA_NUM_THREADS``)."""
    return GymVecEnv(scenario, num_envs, seed=seed, render_mode=render_mode,
                     action_filter=action_filter, threads=threads,
                     autoreset_mode=autoreset_mode, **overrides)


def _from_slots(num_envs: int = 8, scenario: str = "sync", **kwargs) -> GymVecEnv:
    """``gymnasium.make_vec``'s entry point: ``num_envs`` counts slots (Gymnasium's meaning), so
    it must be a multiple of the scenario's body count."""
    from envs.config import check_names
    from envs.rigid_body_sync import _options_config  # the one home of the override aliases

    # a misspelt argument is named as one (else it is only "unknown config field")
    check_names({k: v for k, v in kwargs.items() if k not in _VEC_ARGS and k != "max_cycles"},
                arguments=("num_envs", "scenario") + _VEC_ARGS)
    n = _options_config(scenario, {k: v for k, v in kwargs.items()
                                   if k not in _VEC_ARGS}).n_agents
    if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) \
            or num_envs < n or num_envs % n:
        raise ValueError(f"gymnasium.make_vec({ENV_ID!r}): num_envs counts slots (envs x "
                         f"bodies) and must be a positive multiple of n_agents = {n} for "
                         f"{scenario!r}, got {num_envs!r}")
    return GymVecEnv(scenario, int(num_envs) // n, **kwargs)


_VEC_ARGS = ("seed", "render_mode", "action_filter", "threads", "autoreset_mode")


def _no_single_env(**kwargs):
    """``gymnasium.make(ENV_ID)``: there is no one-agent env to make; say what there is (else
    Gymnasium's own error says only that the id has no entry point)."""
    raise gym.error.Error(
        f"{ENV_ID} is multi-agent (one slot per body) and has no single-agent env: build its "
        f"vector env with gymnasium.make_vec('training.gym_vec:{ENV_ID}', num_envs=E * n, "
        "scenario=...) (the default vectorization_mode; 'sync' and 'async' have no env to copy), "
        "or the PettingZoo env with envs.rigid_body_sync_v0.parallel_env(scenario)")


def register() -> None:
    """Register :data:`ENV_ID` with Gymnasium (idempotent)."""
    if ENV_ID not in gym.registry:
        gym.register(ENV_ID, entry_point=_no_single_env, vector_entry_point=_from_slots)


register()
