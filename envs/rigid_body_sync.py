"""# Rigid Body Sync

| | |
|---|---|
| Import | `from envs import rigid_body_sync_v0` |
| API | `rigid_body_sync_v0.parallel_env(...)` (Parallel), `rigid_body_sync_v0.env(...)` (AEC) |
| Agents | `body_0 ... body_{n-1}` |
| Actions | `Box(-1, 1, (3 - m_i + 3,))`; planar `Box(-1, 1, (2,))` |
| Observations | `Box(float32, (D,))`, layout published as `env.unwrapped.obs_layout` |
| State | `Box(float32, (12 n,))`: positions, then row-major rotations |

## Description
n rigid bodies in SE(3) must *output synchronize*: agree on position (or on a formation given by
offsets `d_i`, so that `p_i + d_i` agree) and on attitude, exchanging information only with their
graph neighbours, under nonholonomic constraints, without colliding with each other or with
spherical obstacles. The mathematics is `SPEC.md`'s; every formula lives once in `envs/core/`.

## Action space
Body velocities along the *allowed* directions only (SPEC 4), each in [-1, 1] and scaled:
`3 - m_i` linear coefficients along the allowed body axes (m = 0: x, y, z; m = 1: x, z; m = 2: x)
times `v_max`, then the body angular velocity times `w_max`. Planar: forward speed (body x) times
`v_max`, yaw rate times `w_max`. Out-of-range values are clipped; NaN/inf and wrong shapes are
errors. The twist is held for `dt` and integrated exactly on SE(3) (SPEC 2).

## Observation space
Everything in the observing body's frame, nothing global (`envs/core/layout.py`):

| block | slots | fields |
|---|---|---|
| `reference` | 1 | `v_c` = `R_i^T v_c` (3), `w_c` (3) |
| `neighbours` | max in-degree | `offset` = `R_i^T (z_j - z_i)` (3), `attitude` = `R_i^T R_j` (9), `weight` (1), `mask` (1) |
| `nearby` | `n_nearby` | `position` = `R_i^T (p_j - p_i)` (3), `mask` (1): nearest bodies within `sensing_radius` |
| `obstacles` | `n_obstacle_slots` | `point` = `R_i^T (pt_ik - p_i)` (3), `mask` (1): nearest surfaces within `sensing_radius` |

Read fields by name: `env.unwrapped.obs_layout.get(obs, "neighbours", "attitude")`.

## Rewards
Built from the body's share `-V_i` of the potential `V_c` (SPEC 6), each avoidance term capped at
`u_cap`; modes `potential` (default, `-V_i dt`), `progress` (`V_i(t) - V_i(t + dt)`), `global`
(`-mean V dt` to everyone), `log_progress` (`log(V_i(t) + c) - log(V_i(t + dt) + c)`, `c =
log_progress_c`, default 1e-3: the mode that trains to the thresholds, since `V` is quadratic and
the other modes pay almost nothing for the last factor of ten of precision); scaled by
`reward_scale`, minus `effort_weight (|v|^2 + |w|^2) dt`, minus `collision_penalty` for a body in
a collision (under `global` both are averaged over the bodies too: every body gets the same
reward). Always finite.

## Starting state
Seeded from `np_random` (`reset(seed=...)`, an integer >= 0; anything else is a `ValueError`):
`lattice` (jittered lattice sites) or `ring` (a wide
jittered circle) positions, attitudes within `init_attitude` of the identity. Or given:
`reset(options={"positions": (n, 3), "rotations": (n, 3, 3)})`, validated: a matrix whose
defect (`max |R^T R - I|`, `|det R - 1|`) is at most 1e-6 starts as its nearest rotation, and in
the planar variant a start within 1e-9 of the plane (`|z|` and the tilt entries of `R`) starts
exactly in it.

## Episode end
Termination for every body at the first collision (body-body when `collisions`, body-obstacle
always). Truncation at `max_steps` (alias `max_cycles`); a collision at the last step is a
termination only (`truncated` stays False). Then `agents` is empty; the parallel
env's `step` raises until `reset` (the AEC env's, PettingZoo's order-enforcing wrapper, warns and
does nothing, as for any AEC env).

## Arguments
`scenario` (one of `envs.SCENARIOS`), `render_mode` (`None`, `"human"`, `"rgb_array"`), and any
field of `envs.config.Config` as an override, e.g. `n_agents`, `graph`, `constraints`, `planar`,
`obstacles`, `offsets`, `collision_radius`, `avoidance_radius`, `dt`, `max_steps`, `v_max`,
`w_max`, `v_c`, `w_c`, `reward_mode`, ... A misspelled one raises `KeyError`. `threads` (default
1; `None`: `NUMBA_NUM_THREADS`): numba threads stepping this env, which from 64 bodies splits its
bodies between them, bit for bit as on one thread. More pay on idle cores only (a 1,000-body step
about 1.7x faster on two); on busy ones, or with several envs in processes (SB3's
`SubprocVecEnv`), every parallel region waits for a descheduled thread (a 100-body step took 40
ms on two threads of a busy machine, 0.15 ms on one).

## Infos
`position_error`, `attitude_error` (SPEC 7, global), `min_clearance` (this body, now: distance
minus r to the nearest obstacle surface, or body when `collisions`; capped at `sensing_radius - r`), `collisions` (bodies in collision so far), `potential` (`V_c`, capped U),
`potential_share` (`V_i`), `synchronized`.

## Version history
- v0: initial release.
"""
from __future__ import annotations

import copy
import difflib
import warnings
from types import MappingProxyType

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from .config import check_names, real_array
from .core.batch import REAL_KINDS, BatchSim, thread_count
from .scenarios import make_config

_OPTION_KEYS = ("positions", "rotations")


def _few(names: list, many: str | None = None, limit: int = 8) -> str:
    """``names`` as a list when at most ``limit``, else ``many``, or its first ``limit`` and a
    count."""
    if len(names) <= limit:
        return repr(list(names))
    return many or f"{list(names[:limit])!r} and {len(names) - limit} more"


def pose_options(options, n: int, where: str = "reset", stacklevel: int = 2):
    """``(positions, rotations)`` of reset ``options`` (``None`` or a dict) for ``n`` bodies,
    each a float64 array or ``None`` (then sampled); their values are the sim's check. A key close
    to a known one is a ``KeyError`` (a misspelt pose must not silently become a random start);
    other unknown keys are ignored with a warning (``pettingzoo.test`` passes ``{"options": 1}``),
    ``stacklevel`` counted from the caller (2: its caller's line).
    """
    if options is None:
        options = {}
    elif not isinstance(options, dict):
        raise ValueError(f"{where}: options must be a dict with keys {list(_OPTION_KEYS)}, "
                         f"got {type(options).__name__}")
    unknown = [k for k in options if k not in _OPTION_KEYS]
    for k in unknown:
        close = difflib.get_close_matches(str(k), _OPTION_KEYS, n=1, cutoff=0.8)
        if close:
            raise KeyError(f"{where}: unknown option {k!r}; did you mean {close[0]!r}? Known: "
                           f"{list(_OPTION_KEYS)}")
    if unknown:
        warnings.warn(f"{where}: ignoring unknown options {unknown}; known: "
                      f"{list(_OPTION_KEYS)}", stacklevel=stacklevel + 1)
    return (_pose_option(options, "positions", (n, 3)),
            _pose_option(options, "rotations", (n, 3, 3)))


def _pose_option(options: dict, key: str, shape: tuple):
    """``options[key]`` as a float64 array, or ``None``; shape and values are the sim's check."""
    value = options.get(key)
    if value is None:
        return None
    arr = real_array(value, REAL_KINDS)
    if arr is None:
        raise ValueError(f"reset options: {key!r} must be a real array of shape {shape}, got "
                         f"{value!r}")
    return arr.astype(np.float64)



def check_seed(seed, where: str = "reset", allow_none: bool = True):
    """``seed`` as a Python int (``None`` stays ``None`` if allowed); ``ValueError`` naming it
    unless it is an integer >= 0 (a bool is not: ``True`` would silently be seed 1)."""
    if seed is None and allow_none:
        return None
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
        what = "None or an integer >= 0" if allow_none else "an integer >= 0"
        raise ValueError(f"{where}: seed must be {what}, got {seed!r}")
    return int(seed)


def _options_config(scenario: str, overrides: dict):
    overrides = dict(overrides)
    if "max_cycles" in overrides:  # PettingZoo's name for the horizon
        if "max_steps" in overrides:
            raise ValueError("give 'max_steps' or its alias 'max_cycles', not both")
        overrides["max_steps"] = overrides.pop("max_cycles")
        try:
            return make_config(scenario, **overrides)
        except ValueError as err:  # name what the caller wrote too
            if "'max_steps'" in str(err):
                raise ValueError(f"{err} (given as 'max_cycles')") from None
            raise
    return make_config(scenario, **overrides)


class raw_env(ParallelEnv):
    """The ParallelEnv view of one env of :class:`envs.core.batch.BatchSim`."""

    _BASE_METADATA = {"render_modes": ["human", "rgb_array"], "name": "rigid_body_sync_v0",
                      "is_parallelizable": True}

    def __init__(self, scenario: str = "sync", render_mode: str | None = None, threads=1,
                 **overrides):
        if render_mode is not None and render_mode not in self._BASE_METADATA["render_modes"]:
            raise ValueError(f"render_mode: expected None or one of "
                             f"{self._BASE_METADATA['render_modes']}, got {render_mode!r}")
        check_names({k: v for k, v in overrides.items() if k != "max_cycles"},
                    arguments=("scenario", "render_mode", "threads"))
        threads = thread_count(threads, "rigid_body_sync_v0")
        self.config = cfg = _options_config(scenario, overrides)
        self.metadata = dict(self._BASE_METADATA, render_fps=max(1, round(1.0 / cfg.dt)))
        self.render_mode = render_mode
        self._sim = BatchSim(cfg, num_envs=1, threads=threads)
        self.obs_layout = self._sim.layout
        self.action_model = self._sim.action_model
        n = cfg.n_agents
        self.possible_agents = [f"body_{i}" for i in range(n)]
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self._agent_set = frozenset(self.possible_agents)
        self.agents = []
        self._sizes = self.action_model.sizes.tolist()
        self._uniform_size = len(set(self._sizes)) == 1
        low, high = self._obs_bounds()
        # one Box built, then shallow copies (each its own generator, the bound arrays shared and
        # read-only): 4 us a body instead of Box's 47 (12 s of a 100,000-body env's construction)
        obs_box = spaces.Box(low, high, dtype=np.float32)
        act_boxes = {k: spaces.Box(-1.0, 1.0, (k,), dtype=np.float32) for k in set(self._sizes)}
        for box in (obs_box, *act_boxes.values()):  # shared: an edit of one would change all
            for arr in (box.low, box.high, box.bounded_below, box.bounded_above):
                arr.setflags(write=False)
        self._obs_spaces = {a: copy.copy(obs_box) for a in self.possible_agents}
        self._act_spaces = {a: copy.copy(act_boxes[self._sizes[i]])
                            for i, a in enumerate(self.possible_agents)}
        self.state_space = spaces.Box(
            np.concatenate([np.full(3 * n, -np.inf), np.full(9 * n, -1.0)]).astype(np.float32),
            np.concatenate([np.full(3 * n, np.inf), np.full(9 * n, 1.0)]).astype(np.float32),
            dtype=np.float32)
        self._actions = np.zeros((1, n, 6))
        self._np_random = None
        self._np_random_seed = None
        self._renderer = None
        self._started = False

    # ------------------------------------------------------------------ spaces
    def _obs_bounds(self):
        cfg, L = self.config, self.obs_layout
        low = np.full(L.size, -np.inf, dtype=np.float64)
        high = np.full(L.size, np.inf, dtype=np.float64)

        def put(block, field, lo, hi):
            b = L.block(block)
            f = b.field_offset(field)
            size = dict(b.fields)[field]
            for s in range(b.slots):
                start = b.offset + s * b.width + f
                low[start : start + size] = lo
                high[start : start + size] = hi

        pad = 1e-6  # float32 rounding of values that sit exactly on a bound
        vc = float(np.linalg.norm(cfg.v_c)) * (1 + pad) + pad
        put("reference", "v_c", -vc, vc)
        put("reference", "w_c", cfg.w_c - pad * (1 + np.abs(cfg.w_c)),
            cfg.w_c + pad * (1 + np.abs(cfg.w_c)))
        put("neighbours", "attitude", -1.0, 1.0)
        put("neighbours", "weight", 0.0, float(cfg.graph.max_weight) * (1 + pad))
        put("neighbours", "mask", 0.0, 1.0)
        put("nearby", "position", -cfg.sensing_radius, cfg.sensing_radius)
        put("nearby", "mask", 0.0, 1.0)
        reach = max(cfg.sensing_radius, float(cfg.obstacle_radii.max(initial=0.0)))
        put("obstacles", "point", -reach, reach)
        put("obstacles", "mask", 0.0, 1.0)
        return low.astype(np.float32), high.astype(np.float32)

    @property
    def observation_spaces(self):
        """Every agent's observation space (PettingZoo's dict attribute; read-only view)."""
        return MappingProxyType(self._obs_spaces)

    @property
    def action_spaces(self):
        """Every agent's action space (PettingZoo's dict attribute; read-only view)."""
        return MappingProxyType(self._act_spaces)

    def observation_space(self, agent):
        return self._obs_spaces[self._check_agent(agent)]

    def action_space(self, agent):
        return self._act_spaces[self._check_agent(agent)]

    def _check_agent(self, agent):
        if agent not in self._index:
            raise KeyError(f"unknown agent {agent!r}; agents are {self._all_text()}")
        return agent

    def _all_text(self) -> str:
        """The agents for a message: a list up to a few, else the range (a list of 100,000
        names made a 1 MB message)."""
        return _few(self.possible_agents, "body_0 ... body_" + str(self.config.n_agents - 1))

    # ------------------------------------------------------------------ seeding
    @property
    def np_random(self) -> np.random.Generator:
        if self._np_random is None:
            self._np_random, self._np_random_seed = seeding.np_random()
        return self._np_random

    @property
    def np_random_seed(self):
        return self._np_random_seed

    # ------------------------------------------------------------------ API
    def reset(self, seed: int | None = None, options: dict | None = None):
        seed = check_seed(seed)
        positions, rotations = pose_options(options, self.config.n_agents)
        if seed is not None:
            rng, seed_used = seeding.np_random(seed)
        elif self._np_random is None:  # kept only if the reset succeeds, as a seeded one
            rng, seed_used = seeding.np_random()
        else:
            rng, seed_used = self._np_random, self._np_random_seed
        # a rejected start consumes no randomness: BatchSim.reset puts the generator back
        self._sim.reset(rng, positions=positions, rotations=rotations)
        self._np_random, self._np_random_seed = rng, seed_used
        self.agents = list(self.possible_agents)
        self._started = True
        if self._renderer is not None:
            self._renderer.reset(self._sim.p[0])
        obs = self._sim.obs[0].copy()
        return dict(zip(self.possible_agents, obs)), self._infos()

    def step(self, actions: dict):
        if not self._started:
            raise ValueError("step: call reset() before the first step")
        if not self.agents:
            raise ValueError("step: the episode has ended (terminated or truncated); call reset()")
        self._actions[0] = self._decode(actions)
        sim = self._sim
        sim.step(self._actions)
        obs = sim.obs[0].copy()
        agents = self.possible_agents
        rew = sim.rewards[0].tolist()
        term = bool(sim.terminated[0])
        trunc = bool(sim.truncated[0])
        observations = dict(zip(agents, obs))  # row views of a fresh copy
        rewards = dict(zip(agents, rew))
        terminations = dict.fromkeys(agents, term)
        truncations = dict.fromkeys(agents, trunc)
        infos = self._infos()
        if term or trunc:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return observations, rewards, terminations, truncations, infos

    def _decode(self, actions) -> np.ndarray:
        """Validated padded actions (n, 6); raises before any state changes."""
        if not isinstance(actions, dict):
            raise ValueError(f"step: actions must be a dict agent -> array, got "
                             f"{type(actions).__name__}")
        if actions.keys() != self._agent_set:  # the common case costs one set comparison
            for a in actions:
                if a not in self._index:
                    raise KeyError(f"step: unknown agent {a!r}; agents are {self._all_text()}")
            # every body lives until the episode ends, so the check reads possible_agents:
            # `self.agents` is a public list a caller may have changed by hand
            missing = [a for a in self.possible_agents if a not in actions]
            if missing:
                raise KeyError(f"step: no action for {_few(missing)}; expected one for every "
                               f"live agent, {self._all_text()}")
        n = self.config.n_agents
        out = np.zeros((n, 6))
        if self._uniform_size:
            try:
                arr = np.asarray([actions[a] for a in self.possible_agents])
            except Exception:  # noqa: BLE001 - the slow path below names the agent
                arr = None
            k = self._sizes[0]
            # dtype kind check: a float64 cast would accept "0.5" and drop imaginary parts
            # (wider floats than float64 take the slow path: finite ones may overflow in it)
            if arr is not None and arr.shape == (n, k) and arr.dtype.kind in REAL_KINDS and \
                    arr.dtype.itemsize <= 8:
                if np.isfinite(arr).all():
                    out[:, :k] = arr
                    return out
        for i, a in enumerate(self.possible_agents):  # slow path: find and name the culprit
            out[i, : self._sizes[i]] = self._one_action(a, actions[a], self._sizes[i])
        return out

    def check_action(self, agent, action) -> np.ndarray:
        """Raise as :meth:`step` would on ``agent``'s ``action`` alone (the AEC env's check at
        the agent's own turn); returns it checked, as a float64 copy of its own."""
        if agent not in self._index:
            raise KeyError(f"step: unknown agent {agent!r}; agents are {self._all_text()}")
        return self._one_action(agent, action, self._sizes[self._index[agent]])

    @staticmethod
    def _one_action(agent, act, size):
        x = real_array(act, REAL_KINDS)
        if x is None:
            raise ValueError(f"step: action of {agent} must be real numbers, shape ({size},); "
                             f"got {act!r}")
        if x.shape != (size,):
            raise ValueError(f"step: action of {agent} must have shape ({size},), got {x.shape}")
        if not np.isfinite(x).all():
            raise ValueError(f"step: action of {agent} must be finite, got {x.tolist()}")
        with np.errstate(over="ignore"):
            y = x.astype(np.float64)
        if not np.isfinite(y).all():  # a long double beyond float64's range
            raise ValueError(f"step: action of {agent} must be finite in float64 (at most "
                             f"{np.finfo(np.float64).max:.4g}), got {x!r}")
        return y

    def _infos(self) -> dict:
        sim = self._sim
        e_p = float(sim.e_p[0])
        e_R = float(sim.e_R[0])
        V = sim.V[0]
        base = {"position_error": e_p, "attitude_error": e_R, "min_clearance": 0.0,
                "collisions": int(sim.collisions[0]), "potential": float(V.sum()),
                "potential_share": 0.0,
                "synchronized": bool(e_p < self.config.eps_p and e_R < self.config.eps_R)}
        out = {}
        # one shared template copied per agent: a dict literal per agent costs ~1.5x more
        for a, c, v in zip(self.possible_agents, sim.clearance[0].tolist(), V.tolist()):
            d = base.copy()
            d["min_clearance"] = c
            d["potential_share"] = v
            out[a] = d
        return out

    # ------------------------------------------------------------------ extras
    def state(self) -> np.ndarray:
        """Global state for centralized critics: positions (3n) then rotations (9n), float32."""
        if not self._started:
            raise ValueError("state: call reset() first")
        return np.concatenate([self._sim.p[0].ravel(), self._sim.R[0].ravel()]).astype(
            np.float32)

    def poses(self):
        """Copies of positions (n, 3) and rotations (n, 3, 3)."""
        if not self._started:
            raise ValueError("poses: call reset() first")
        return self._sim.p[0].copy(), self._sim.R[0].copy()

    @property
    def twists(self) -> np.ndarray:
        """Copy of the body twists (n, 6) = (v, w) applied in the last step."""
        if not self._started:
            raise ValueError("twists: call reset() first")
        return self._sim.twist[0].copy()

    @property
    def num_steps(self) -> int:
        return int(self._sim.t[0])

    def render(self):
        if self.render_mode is None:
            warnings.warn("render() called with render_mode=None; pass render_mode='rgb_array' "
                          "or 'human' to the constructor", stacklevel=2)
            return None
        if not self._started:
            # the sim holds placeholder poses until reset(): drawing them would show a start
            # that is not the episode's
            raise ValueError("render: call reset() first")
        if self._renderer is None:
            from .render import Renderer  # matplotlib only when rendering

            self._renderer = Renderer(self.config, self._sim.p[0])
        p, R = self._sim.p[0], self._sim.R[0]
        if self.render_mode == "rgb_array":
            return self._renderer.rgb(p, R, step=self.num_steps)
        self._renderer.show(p, R, step=self.num_steps)
        return None

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_renderer"] = None
        # pickle drops the read-only flag, and numba compiles (and caches) one kernel per flag
        # combination: restore the flags so that a clone runs the very same machine code. The
        # list holds the arrays themselves; the pickle memo maps them to the clone's copies.
        state["_read_only"] = _read_only_arrays(self.__dict__, [], set())
        return state

    def __setstate__(self, state):
        state = dict(state)
        read_only = state.pop("_read_only", ())
        self.__dict__.update(state)
        for arr in read_only:
            arr.setflags(write=False)


def _read_only_arrays(obj, found: list, seen: set) -> list:
    """Every read-only ndarray reachable from ``obj`` through containers and this package's
    objects that pickle by their ``__dict__`` (``Graph`` rebuilds, and re-freezes, its own)."""
    if id(obj) in seen:
        return found
    seen.add(id(obj))
    if isinstance(obj, np.ndarray):
        if not obj.flags.writeable:
            found.append(obj)
    elif isinstance(obj, (list, tuple)):
        for x in obj:
            _read_only_arrays(x, found, seen)
    elif isinstance(obj, dict):
        for x in obj.values():
            _read_only_arrays(x, found, seen)
    elif (type(obj).__module__.startswith("envs.") and hasattr(obj, "__dict__")
          and type(obj).__reduce__ is object.__reduce__):
        _read_only_arrays(vars(obj), found, seen)
    return found
