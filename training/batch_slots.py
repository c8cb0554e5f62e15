"""The batched core as ``num_envs * n`` slots: what the SB3 and the Gymnasium vector envs share.

:class:`BatchSlots` is a mixin holding one :class:`envs.core.batch.BatchSim`, slot ``e * n + i``
being body ``i`` of env ``e``. It owns the construction checks (one action size for parameter
sharing), each env's own start stream (env ``e`` from ``seeded_rng(seed + e)``, continued at
every reset), action checks and padding, the per-episode bookkeeping (returns, lowest clearance,
first synchronized step) and the end-of-episode record; :mod:`training.vec_env` and
:mod:`training.gym_vec` only translate these into their library's step and info conventions.
It imports neither SB3 nor Gymnasium.
"""
from __future__ import annotations

import inspect
import math
import time

import numpy as np

from envs.config import check_names, real_array
from envs.core.batch import REAL_KINDS, BatchSim, seeded_rng, thread_count
from envs.rigid_body_sync import pose_options, raw_env


def _described(x) -> str:
    """``x``'s dtype and shape as numpy reads it, or that numpy cannot (its ``__array__``
    raised: a torch tensor that requires grad)."""
    try:
        a = np.asarray(x)
    except Exception:  # noqa: BLE001 - whatever x.__array__ raises
        return f"a {type(x).__name__} that numpy cannot read"
    return f"{a.dtype} {a.shape}"


class BatchSlots:
    """Mixin: see the module docstring. ``batch_size`` is the number of simulated envs,
    ``n_agents`` the bodies per env; ``slots`` is their product."""

    def _init_slots(self, who: str, scenario: str, num_envs, seed, render_mode, action_filter,
                    threads, overrides: dict):
        """Build the batch; ``who`` names the caller in errors. Returns the ParallelEnv template
        (the one home of the spaces and of the config's validation)."""
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) \
                or num_envs < 1:
            raise ValueError(f"{who}: num_envs must be an integer >= 1, got {num_envs!r}")
        check_seed(seed, who)
        if render_mode not in (None, "rgb_array"):  # frames come back as arrays (get_images)
            raise ValueError(f"{who}: render_mode must be None or 'rgb_array', got "
                             f"{render_mode!r}")
        check_filter(action_filter, who)
        thread_count(threads, f"{who}")  # named as this constructor's argument, not BatchSim's
        # a misspelt argument of the constructor is named as one, not as a config field
        own = [a for a, prm in inspect.signature(type(self).__init__).parameters.items()
               if a != "self" and prm.kind is not prm.VAR_KEYWORD]
        check_names({k: v for k, v in overrides.items() if k != "max_cycles"}, tuple(own))
        template = raw_env(scenario, render_mode=render_mode, **overrides)
        self.config = cfg = template.config
        self.scenario = scenario
        sizes = template.action_model.sizes
        if len(set(sizes.tolist())) > 1:
            raise ValueError(
                f"{who}: parameter sharing needs one action space, but the bodies' action "
                f"sizes differ ({dict(zip(template.possible_agents, sizes.tolist()))}, from "
                f"constraints m = {cfg.constraints.tolist()}); give every body the same "
                f"constraints, or use the ParallelEnv with one policy per action size")
        self.n_agents = n = cfg.n_agents
        self.batch_size = E = int(num_envs)
        self.slots = E * n
        self.action_size = int(sizes[0])
        self.possible_agents = list(template.possible_agents)
        self.render_mode = render_mode
        self.sim = BatchSim(cfg, num_envs=E, threads=threads)
        self.obs_layout = self.sim.layout
        self.action_model = self.sim.action_model
        self._who = who
        self._base_seed = int(seed)
        self._rngs = [seeded_rng(self._base_seed + e) for e in range(E)]
        self._pending_seed = None
        self.action_filter = action_filter
        self._padded = np.zeros((E, n, 6))
        self._returns = np.zeros(E * n)
        self._min_clear = np.full(E, np.inf)
        # as baselines.episode_metrics: no clearance where nothing counts as a collision (else
        # the env's cap, sensing_radius - r, would read as one)
        self._can_hit = bool(cfg.collisions) or len(cfg.obstacles) > 0
        self._first_sync = np.full(E, -1, dtype=np.int64)
        # where a start may fail to draw, each step keeps what it overwrites, to be put back if
        # a restart fails (the copy costs ~18 % of a 6-body step)
        self._undo = None if self.sim.start_always_valid else \
            [np.empty_like(a) for a in self.sim._state_arrays() + (self._returns,)]
        self._t0 = time.time()
        self._ep_start = np.full(E, time.perf_counter())  # each env's episode, for gym_vec's "t"
        self._renderers = None
        self._started = False
        return template

    # ------------------------------------------------------------------ seeding and reset
    def _reset_slots(self, seed=None, options=None) -> np.ndarray:
        """Reset every env: env ``e`` from ``seeded_rng(seed + e)`` (``seed``: given, else the
        pending one if set), else continuing each env's stream; returns the (slots, D)
        observations (a copy). ``options``: the ParallelEnv's reset options (``positions`` (n, 3),
        ``rotations`` (n, 3, 3); a missing one is drawn from the env's stream), one dict for every
        env, or a list of ``batch_size`` (a dict or ``None`` each). If a start cannot be drawn
        or a pose is invalid, the ``ValueError`` leaves everything as it was, the pending seed
        included."""
        seed = self._pending_seed if seed is None else seed
        rngs = self._rngs if seed is None else \
            [seeded_rng(seed + e) for e in range(self.batch_size)]
        groups = self._pose_groups(options)
        if not groups:
            self.sim.reset(rngs)  # on error, the batch and its generators are as they were
        else:
            self._reset_posed(rngs, groups)
        if seed is not None:
            self._base_seed, self._rngs, self._pending_seed = seed, rngs, None
        self._returns[:] = 0.0
        self._min_clear[:] = self.sim.clearance.min(axis=1)
        self._first_sync[:] = np.where(self.sim.synchronized, 0, -1)
        self._ep_start[:] = time.perf_counter()
        self._started = True
        if self._renderers is not None:
            for e, r in enumerate(self._renderers):
                r.reset(self.sim.p[e])
        return self.sim.obs.reshape(self.slots, -1).copy()

    def _pose_groups(self, options) -> list:
        """``[(env ids, positions, rotations)]`` of the envs that ``options`` (see
        :meth:`_reset_slots`) gives poses, one entry per options dict, each parsed as the
        ParallelEnv parses its own; ``[]`` if none does."""
        E, where = self.batch_size, f"{self._who}: reset"
        if options is None or isinstance(options, dict):
            options = [options] * E
        elif not isinstance(options, (list, tuple)) or len(options) != E:
            raise ValueError(f"{where}: options must be a dict (every env) or a list of "
                             f"{E} (one per simulated env), got {options!r}")
        groups = {}
        for e, opt in enumerate(options):
            if opt:
                groups.setdefault(id(opt), (opt, []))[1].append(e)
        out = []
        for opt, ids in groups.values():
            positions, rotations = pose_options(opt, self.n_agents, where, stacklevel=4)
            if positions is not None or rotations is not None:
                out.append((np.array(ids), positions, rotations))
        return out

    def _reset_posed(self, rngs, groups) -> None:
        """Every env reset from its stream, those of ``groups`` (:meth:`_pose_groups`) to their
        poses; on a ``ValueError`` the batch and the generators are put back as they were (a
        later group may fail after an earlier one was written)."""
        sim = self.sim
        kept = [a.copy() for a in sim._state_arrays()]
        states = [g.bit_generator.state for g in rngs]
        posed = np.zeros(self.batch_size, np.bool_)
        try:
            for ids, positions, rotations in groups:
                posed[ids] = True
                sim.reset([rngs[e] for e in ids], env_ids=ids, positions=positions,
                          rotations=rotations)
            rest = np.flatnonzero(~posed)
            if rest.size:
                sim.reset([rngs[e] for e in rest], env_ids=rest)
        except ValueError:
            for mine, old in zip(sim._state_arrays(), kept):
                mine[...] = old
            for g, state in zip(rngs, states):
                g.bit_generator.state = state
            raise

    def _restart(self, ids) -> None:
        """Start the next episode of the envs ``ids`` from their own streams. If a start cannot
        be drawn, the step just taken is undone (:meth:`_step_slots` kept what it overwrote)
        and the ``ValueError`` raised: the vector env is as it was before that step."""
        sim, n = self.sim, self.n_agents
        try:
            sim.reset([self._rngs[e] for e in ids], env_ids=ids)
        except ValueError as err:
            if self._undo is not None:  # else no start can fail
                *state, returns = self._undo
                for mine, kept in zip(sim._state_arrays(), state):
                    mine[...] = kept
                self._returns[:] = returns
                self._min_clear, self._first_sync = self._kept
            # the envs' streams are put back too, so the same step fails again: say how on
            raise ValueError(f"{err} [auto-reset of envs {np.asarray(ids).tolist()}: the step was "
                             "undone and would fail again; reset(seed=...) with another seed, "
                             "or change the config]") from None
        self._returns.reshape(-1, n)[ids] = 0.0
        self._min_clear[ids] = sim.clearance[ids].min(axis=1)
        self._first_sync[ids] = np.where(sim.synchronized[ids], 0, -1)
        self._ep_start[ids] = time.perf_counter()
        if self._renderers is not None:
            for e in ids:
                self._renderers[e].reset(sim.p[e])

    # ------------------------------------------------------------------ step
    def _step_slots(self, actions) -> np.ndarray:
        """Check ``actions`` (slots, k), step every env that has not ended (an ended one waits
        for :meth:`_restart`) and update the episode records; returns the (E,) mask of envs that
        ended in this step."""
        if not self._started:
            raise ValueError("step: call reset() before the first step")
        E, n, k = self.batch_size, self.n_agents, self.action_size
        a = real_array(actions, REAL_KINDS)
        if a is None or a.shape != (E * n, k):
            got = f"{a.dtype} {a.shape}" if a is not None else _described(actions)
            raise ValueError(f"step: actions must be real numbers of shape ({E * n}, {k}) (one row "
                             f"per slot e * n + i), got {got}")
        sim = self.sim
        waiting = sim.terminated | sim.truncated  # ended before this step: not stepped
        given = a
        if a.dtype.itemsize > 8:  # a long double: finite ones beyond float64's range overflow
            with np.errstate(over="ignore"):
                a = a.astype(np.float64)
        if not np.isfinite(a).all():
            # an env that waits for its restart ignores its slots' actions (gym_vec's
            # NEXT_STEP), as SyncVectorEnv never hands them to the env
            bad = ~np.isfinite(a).all(axis=1) & np.repeat(~waiting, n)
            if bad.any():
                slot = int(np.flatnonzero(bad)[0])
                wide = np.isfinite(given[slot]).all()
                shown = "[" + ", ".join(str(x) for x in given[slot]) + "]"
                raise ValueError(f"step: action of slot {slot} (env {slot // n}, "
                                 f"{self.possible_agents[slot % n]}) must be finite"
                                 + (f" in float64 (at most {np.finfo(np.float64).max:.4g})"
                                    if wide else "") + f", got {shown}")
        self._padded[:, :, :k] = a.reshape(E, n, k)
        if waiting.any():
            self._padded[waiting] = 0.0
        padded = self._padded
        if self.action_filter is not None:  # residual or safety map, from what the bodies saw
            padded = self._filtered(self.action_filter(sim.obs, padded))
        if self._undo is not None:  # what a failed restart puts back
            for kept, mine in zip(self._undo, sim._state_arrays() + (self._returns,)):
                np.copyto(kept, mine)
            self._kept = self._min_clear, self._first_sync  # replaced below, never written
        sim.step(padded)
        stepped = np.repeat(~waiting, n)
        self._returns += np.where(stepped, sim.rewards.reshape(E * n), 0.0)
        self._min_clear = np.where(waiting, self._min_clear,
                                   np.minimum(self._min_clear, sim.clearance.min(axis=1)))
        synced = sim.synchronized
        self._first_sync = np.where((self._first_sync < 0) & synced & ~waiting, sim.t,
                                    self._first_sync)
        return (sim.terminated | sim.truncated) & ~waiting

    def _filtered(self, out) -> np.ndarray:
        """The action filter's output, checked as the policy's actions are (nothing is stepped
        on error): real and finite, of shape (E, n, 6)."""
        E, n = self.batch_size, self.n_agents
        a = np.asarray(out)
        if a.shape != (E, n, 6) or a.dtype.kind not in REAL_KINDS:
            raise ValueError(f"step: action_filter must return real numbers of shape ({E}, {n}, "
                             f"6) (padded actions), got {a.dtype} {a.shape}")
        bad = ~np.isfinite(a).all(axis=2)
        if bad.any():
            e, i = (int(x) for x in np.argwhere(bad)[0])
            raise ValueError(f"step: action_filter's action of slot {e * n + i} (env {e}, "
                             f"{self.possible_agents[i]}) must be finite, got {a[e, i].tolist()}")
        # the kernels' own type and layout: another would compile them again
        return np.ascontiguousarray(a, dtype=np.float64)

    def _episode_end(self, e: int) -> dict:
        """The record of env ``e``'s episode that just ended: ``truncated`` (the time limit, not a
        collision), ``success`` (synchronized at the end without a collision, SPEC 7),
        ``length``, ``returns`` (n,) per body, and ``metrics`` (the SPEC 7 figures, for
        logging). ``metrics["first_sync_time"]`` (s) is NaN if the bodies never synchronized,
        ``metrics["min_clearance"]`` (the env's, capped at ``sensing_radius - r``) NaN if nothing
        can be hit (no obstacles, body collisions off): floats for numeric users (medians skip
        them); JSON has no NaN, so the writers make them (and any aggregate that is NaN)
        ``null`` (:func:`baselines.report.strict_json`)."""
        sim, cfg, n = self.sim, self.config, self.n_agents
        synced = bool(sim.synchronized[e])
        # a Python bool: Gymnasium's _add_info batches an np.bool_ into an object array
        success = synced and bool(sim.collisions[e] == 0)
        length = int(sim.t[e])
        first = int(self._first_sync[e])
        metrics = {"success": float(success), "e_p": float(sim.e_p[e]),
                   "e_R": float(sim.e_R[e]), "collided": float(sim.collisions[e] > 0),
                   "min_clearance": float(self._min_clear[e]) if self._can_hit else math.nan,
                   "length": length,
                   "first_sync_time": first * cfg.dt if first >= 0 else float("nan")}
        return {"truncated": bool(sim.truncated[e] and not sim.terminated[e]),
                "success": success, "length": length,
                "returns": self._returns[e * n:(e + 1) * n].copy(), "metrics": metrics}

    def _slot_infos(self, e: int, elapsed: float) -> tuple:
        """``(truncated, infos)`` of env ``e``'s episode that just ended: ``infos[i]`` is body
        ``i``'s own ``{"episode": {"r": return, "l": length, "t": elapsed}, "is_success": ...}``,
        body 0's also ``"metrics"``."""
        end = self._episode_end(e)
        infos = [{"episode": {"r": float(end["returns"][i]), "l": end["length"], "t": elapsed},
                  "is_success": end["success"]} for i in range(self.n_agents)]
        infos[0]["metrics"] = end["metrics"]
        return end["truncated"], infos

    def _elapsed(self) -> float:
        """Seconds since the vector env was built: the SB3 vec env's ``episode["t"]`` (SB3's
        ``Monitor`` convention)."""
        return round(time.time() - self._t0, 6)

    def _episode_seconds(self, e: int) -> float:
        """Seconds since env ``e``'s episode began: the Gymnasium vec env's ``episode["t"]``
        (Gymnasium's ``RecordEpisodeStatistics`` convention)."""
        return round(time.perf_counter() - self._ep_start[e], 6)

    # ------------------------------------------------------------------ rendering
    def _frames(self, who: str) -> list:
        """One RGB frame per simulated env (``render_mode="rgb_array"``)."""
        if self.render_mode != "rgb_array":
            raise ValueError(f"{who}: needs render_mode='rgb_array', this vec env has "
                             f"{self.render_mode!r}")
        if not self._started:
            raise ValueError(f"{who}: call reset() first")
        if self._renderers is None:
            from envs.render import Renderer  # matplotlib only when rendering

            self._renderers = [Renderer(self.config, self.sim.p[e])
                               for e in range(self.batch_size)]
        return [r.rgb(self.sim.p[e], self.sim.R[e], step=int(self.sim.t[e]))
                for e, r in enumerate(self._renderers)]

    def __getstate__(self):
        # renderers hold matplotlib figures, which do not pickle: a copy (pickle, deepcopy)
        # draws anew from its first frame on, as the ParallelEnv's does
        state = self.__dict__.copy()
        state["_renderers"] = None
        return state

    def _close_renderers(self) -> None:
        if getattr(self, "_renderers", None) is not None:  # also from a half-built env's __del__
            for r in self._renderers:
                r.close()
            self._renderers = None


def check_seed(seed, who: str = "make_vec_env") -> None:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"{who}: seed must be an integer >= 0, got {seed!r}")


def check_filter(action_filter, who: str) -> None:
    """``TypeError`` unless ``action_filter`` is None or callable."""
    if action_filter is not None and not callable(action_filter):
        raise TypeError(f"{who}: action_filter must be a callable f(obs (E, n, D), padded "
                        f"actions (E, n, 6)) -> padded actions, or None; got {action_filter!r}")


#: what ``set_attr`` may set, with the check the constructor applies to it
SETTABLE = {"action_filter": check_filter}


def set_shared(vec, attr_name: str, value, who: str = "set_attr") -> None:
    """Set ``attr_name`` of ``vec`` (one of :data:`SETTABLE`; every slot shares the one batched
    env); any other attribute is refused with ``AttributeError`` naming it."""
    if attr_name not in SETTABLE:
        if attr_name.startswith("_") or not hasattr(vec, attr_name):
            why = f"{type(vec).__name__} has no public attribute {attr_name!r}"
        else:
            why = (f"{attr_name!r} is fixed when the vec env is built (the batch depends on "
                   f"it; build another)")
        raise AttributeError(f"{who}: {why}; settable: {sorted(SETTABLE)}")
    SETTABLE[attr_name](value, who)
    setattr(vec, attr_name, value)
