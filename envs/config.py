"""``Config``: every number of a set-up, validated once where it is built.

``make_config(scenario, **overrides)`` starts from a preset of :mod:`envs.scenarios` and applies
overrides; a misspelled override, an impossible value or an inconsistent combination raises
``ValueError`` (``KeyError`` for unknown names) naming the field and what it expects.
"""
from __future__ import annotations

import copy
import dataclasses
import difflib
import math
import numbers
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from .core.graph import COMPLETE_MAX, MAX_BODIES, Graph
from .core.initial import WORLD_LIMIT, distinct

REWARD_MODES = ("potential", "progress", "global", "log_progress")
OFFSET_NAMES = ("none", "circle", "lattice")
INIT_NAMES = ("lattice", "ring")


@dataclass(frozen=True, eq=False)  # __eq__ below: arrays compared by value
class Config:
    """One validated set-up. Arrays are normalised: ``graph`` a :class:`Graph`, ``constraints``
    (n,) ints, ``offsets`` (n, 3), ``obstacles`` (K, 4) rows ``(x, y, z, radius)``.

    Build it with :func:`envs.make_config` or :func:`build_config`; ``Config(...)`` itself does not
    validate (``Config(...).replace()`` does). ``graph_weight`` scales a named graph's edges
    only: a weight matrix or :class:`Graph` carries its own weights (a scenario's weight, as
    ``gap_swap``'s 0.4, and :meth:`to_dict`'s already-scaled matrix beside its
    ``graph_weight`` both rely on that)."""

    n_agents: int = 4
    graph: object = "ring"
    graph_weight: float = 1.0
    constraints: object = None
    planar: bool = False
    obstacles: object = ()
    offsets: object = "none"
    formation_spacing: float = 1.0
    collision_radius: float = 0.2
    avoidance_radius: float = 0.6
    collisions: bool = False
    sensing_radius: float | None = None
    n_nearby: int | None = None
    n_obstacle_slots: int | None = None
    dt: float = 0.05
    max_steps: int = 400
    v_max: float = 1.0
    w_max: float = 1.0
    v_c: object = (0.0, 0.0, 0.0)
    w_c: object = (0.0, 0.0, 0.0)
    c_att: float = 1.0
    reward_mode: str = "potential"
    log_progress_c: float = 1e-3
    reward_scale: float = 1.0
    effort_weight: float = 0.0
    collision_penalty: float = 100.0
    u_cap: float = 100.0
    eps_p: float = 0.1
    eps_R: float = 0.05
    init: str = "lattice"
    init_center: object = (0.0, 0.0, 0.0)
    init_spacing: float = 1.0
    init_fill: float = 0.1
    init_radius: float = 4.0
    init_jitter: float = 0.25
    init_attitude: float = math.pi / 4
    scenario: str = field(default="custom", compare=False)

    def __eq__(self, other):
        """The same class and the same values of every field but ``scenario`` (a label), arrays
        and the graph compared entry by entry: a pickled, copied or rebuilt config equals its
        original."""
        if type(other) is not type(self):
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self):
        return hash(self._key())

    def _key(self) -> tuple:
        return tuple(_hashable(getattr(self, f.name)) for f in dataclasses.fields(self)
                     if f.compare)

    def __setstate__(self, state):
        # pickle and deepcopy hand back writable copies of the arrays build_config froze: frozen
        # again, a copy cannot be changed past the checks its original passed
        self.__dict__.update(state)
        if state.get("_raw") is not None:
            for v in state.values():
                if isinstance(v, np.ndarray):
                    v.setflags(write=False)

    # ------------------------------------------------------------------ derived
    @property
    def n(self) -> int:
        return self.n_agents

    @property
    def obstacle_centres(self) -> np.ndarray:
        return self.obstacles[:, :3]

    @property
    def obstacle_radii(self) -> np.ndarray:
        return self.obstacles[:, 3]

    def replace(self, **overrides) -> "Config":
        """A new validated config with ``overrides`` applied to this one's raw fields."""
        raw = getattr(self, "_raw", None)
        if raw is None:  # built directly, not by build_config: start from its field values
            raw = {name: getattr(self, name) for name in FIELD_NAMES}
        cfg = build_config(dict(raw, **overrides), scenario=self.scenario)
        if type(self) is Config:
            return cfg
        # a subclass keeps its class and the values of the fields it adds (validated by it, if
        # at all: build_config knows only Config's)
        out = object.__new__(type(self))
        out.__dict__.update(cfg.__dict__)
        for f in dataclasses.fields(self):
            if f.name not in cfg.__dict__:
                object.__setattr__(out, f.name, getattr(self, f.name))
        return out

    def to_dict(self) -> dict:
        """Plain-Python fields (JSON-friendly)."""
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, Graph):
                v = v.to_plain()
            elif isinstance(v, np.ndarray):
                v = v.tolist()
            out[f.name] = v
        return out


# u_cap may stand far above any U reached (an "uncapped" V_c); rewards stay finite below this
_PENALTY_LIMIT = 1e15
# n_agents: the graph's bound, checked here before any graph is built to name the field
MAX_AGENTS = MAX_BODIES
# max_steps: step counts are int64 in the kernel and t = k dt must stay exact in float64
MAX_STEPS = 2**53
# the neighbours block: 14 floats per slot, max-degree slots per body (complete's bound)
MAX_DEGREE = COMPLETE_MAX - 1
# n_obstacle_slots, n_nearby: 4 floats per slot per body in every observation
MAX_OBSTACLE_SLOTS = 1024
MAX_NEARBY_SLOTS = 1024
# dt: far below any step a simulation takes, far above the float64 subnormals
MIN_DT = 1e-9

FIELD_NAMES = tuple(f.name for f in dataclasses.fields(Config) if f.name != "scenario")
# other libraries' names for a field (PettingZoo's max_cycles, MPE's N), for the error hint
_ALIASES = {"max_cycles": "max_steps", "N": "n_agents"}
# names users pass to a constructor that belong elsewhere
_ELSEWHERE = {"seed": "the seed goes to reset(seed=...)"}


def _fail(name, expected, got):
    raise ValueError(f"config field {name!r}: expected {expected}, got {_short(got)}")


def _hashable(v):
    """A field's value as a hashable that is equal exactly when the values are (-0.0 as 0.0,
    as ``==`` takes them); an unhashable value of another kind by its identity."""
    if isinstance(v, np.ndarray):
        if v.dtype.kind == "f":
            v = v + 0.0  # -0.0 + 0.0 is 0.0
        return ("array", v.dtype.str, v.shape, v.tobytes())
    if sp.issparse(v):  # a Config(...) built directly may hold a sparse weight matrix
        m = sp.csr_array(v, copy=True)
        m.sum_duplicates()
        return ("sparse", m.shape, m.indptr.tobytes(), m.indices.tobytes(),
                _hashable(m.data))
    if isinstance(v, (list, tuple)):
        return (type(v).__name__,) + tuple(_hashable(x) for x in v)
    if isinstance(v, dict):
        return ("dict",) + tuple(sorted((k, _hashable(x)) for k, x in v.items()))
    try:
        hash(v)
    except TypeError:
        return ("id", id(v))
    return v


def _short(x, limit=200) -> str:
    """``repr(x)`` on one line, at most ``limit`` characters (a matrix's repr spans lines)."""
    text = " ".join(repr(x).split())
    return text if len(text) <= limit else text[: limit - 5] + " ...)"


def _positive(name, x, allow_zero=False, limit=WORLD_LIMIT):
    if isinstance(x, np.ndarray) and x.ndim == 0:
        x = x[()]
    # float() would also take "0.05", True, a one-element array, and drop an imaginary part
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, numbers.Real):
        _fail(name, "a real number", x)
    try:
        x = float(x)
    except (TypeError, ValueError, OverflowError):
        _fail(name, f"a finite real number <= {limit:g}", x)
    ok = math.isfinite(x) and (x >= 0 if allow_zero else x > 0) and x <= limit
    if not ok:
        _fail(name, f"a finite number >= 0 and <= {limit:g}" if allow_zero
              else f"a finite number > 0 and <= {limit:g}", x)
    return x


def _int(name, x, lo, hi=None):
    if isinstance(x, np.ndarray) and x.ndim == 0:  # as _positive takes one
        x = x[()]
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, np.integer)) or x < lo \
            or (hi is not None and x > hi):
        _fail(name, f"an integer >= {lo}" + ("" if hi is None else f" and <= {hi}"), x)
    return int(x)


def _name(name, x, names):
    # a 0-d string array passes `in` but is no name (unhashable where it is looked up)
    if not isinstance(x, str) or x not in names:
        _fail(name, f"one of {names}", x)
    return str(x)


def _vec3(name, x):
    a = _floats(x)
    if a is None or a.shape != (3,) or not np.all(np.abs(a) <= WORLD_LIMIT):
        _fail(name, f"3 finite numbers of magnitude <= {WORLD_LIMIT:g}", x)
    return a


def real_array(x, kinds: str = "fiu"):
    """``np.asarray(x)`` if its dtype kind is in ``kinds`` (real numbers), else ``None``: strings,
    ragged lists, complex numbers, objects such as dicts (a float cast would take "0.5" and drop
    imaginary parts), and anything whose own conversion fails (a torch tensor that requires
    grad raises ``RuntimeError``)."""
    try:
        a = np.asarray(x)
    except Exception:  # noqa: BLE001 - whatever x.__array__ raises, x is not real numbers
        return None
    return a if a.dtype.kind in kinds else None


def _floats(x, kinds="fiu"):
    """``x`` as a float array, or ``None`` if it is not real numbers (:func:`real_array`)."""
    a = real_array(x, kinds)
    return None if a is None else a.astype(float)


def check_names(overrides: dict, arguments: tuple = ()) -> None:
    """Reject any override that is not a config field, suggesting the closest config field or
    argument of the caller's own (``arguments``, e.g. ``render_mode``), or where it goes."""
    for key in overrides:
        if key in FIELD_NAMES:
            continue
        if key in _ALIASES:
            hint = f"; did you mean {_ALIASES[key]!r}?"
        elif key in _ELSEWHERE:
            hint = f"; {_ELSEWHERE[key]}"
        else:
            close = difflib.get_close_matches(key, FIELD_NAMES + tuple(arguments), n=1)
            kind = "the argument " if close and close[0] in arguments else ""
            hint = f"; did you mean {kind}{close[0]!r}?" if close else ""
        raise KeyError(f"unknown config field {key!r}{hint} Valid fields: {list(FIELD_NAMES)}")


def build_config(raw: dict, scenario: str = "custom") -> Config:
    """Validate ``raw`` field values and return the normalised :class:`Config`."""
    check_names(raw)
    c = dict(raw)
    n = _int("n_agents", c.get("n_agents", 4), 2, MAX_AGENTS)
    planar = c.get("planar", False)
    if not isinstance(planar, (bool, np.bool_)):
        _fail("planar", "True or False", planar)
    planar = bool(planar)
    collisions = c.get("collisions", False)
    if not isinstance(collisions, (bool, np.bool_)):
        _fail("collisions", "True or False", collisions)
    collisions = bool(collisions)

    r = _positive("collision_radius", c.get("collision_radius", 0.2))
    R = _positive("avoidance_radius", c.get("avoidance_radius", 0.6))
    if not R > r:
        raise ValueError(f"config field 'avoidance_radius': expected R > collision_radius r = {r} "
                         f"(SPEC 4), got {R}")

    # graph
    weight = _positive("graph_weight", c.get("graph_weight", 1.0))
    g = c.get("graph", "ring")
    if isinstance(g, str):
        try:
            graph = Graph.named(str(g), n, weight)
        except ValueError as err:
            if "weights must be <=" not in str(err):
                raise
            # the named graph's own weights times graph_weight went past the bound
            raise ValueError(f"config field 'graph_weight' (graph {g!r}): {err}") from None
    elif isinstance(g, Graph):
        graph = g
    else:
        # a scipy sparse matrix goes to Graph as it is (no dense copy: large graphs)
        W = g if sp.issparse(g) else _floats(g, kinds="fiub")  # booleans: weights of ones
        if W is None:
            _fail("graph", "a graph name, a Graph, or a real n x n weight matrix (dense or "
                  "scipy sparse)", g)
        try:
            graph = Graph(W)
        except ValueError as err:
            raise ValueError(f"config field 'graph': {err}") from None
    if graph.n != n:
        _fail("graph", f"a {n} x {n} weight matrix (n_agents = {n})", f"{graph.n} bodies")
    if graph.max_degree > MAX_DEGREE:  # every body's observation has max_degree slots
        _fail("graph", f"at most {MAX_DEGREE} neighbours a body (each body's observation holds "
              f"14 floats for each of max_degree slots: {graph.max_degree} would make "
              f"{n} x {14 * graph.max_degree} floats a step); use 'grid', 'ring' or 'line'",
              f"a body with {graph.max_degree} neighbours")

    # constraints
    m = c.get("constraints", None)
    if m is None:
        m = 2 if planar else 0
    m_arr = np.array(m, dtype=object)
    if m_arr.ndim == 0:
        m_arr = np.full(n, m_arr.item(), dtype=object)
    if m_arr.shape != (n,) or not all(
        isinstance(x, (int, np.integer)) and not isinstance(x, bool) and 0 <= x <= 2 for x in m_arr
    ):
        _fail("constraints", f"m = 0, 1 or 2, or a list of {n} such values", m)
    m_arr = m_arr.astype(np.int64)
    if planar and np.any(m_arr != 2):
        _fail("constraints", "2 for every body in the planar (unicycle) variant", m)

    # geometry
    obstacles = _obstacles(c.get("obstacles", ()), planar)
    spacing = _positive("formation_spacing", c.get("formation_spacing", 1.0))
    offsets = _offsets(c.get("offsets", "none"), n, spacing, planar)
    if collisions and n > 1:
        i, j, dij = _closest_offsets(offsets, R - 1e-12)
        if i >= 0:
            raise ValueError(
                f"config field 'offsets': with collisions on, formation offsets must satisfy "
                f"|d_i - d_j| >= avoidance_radius = {R} (SPEC 4); bodies {i} and {j} are "
                f"{distinct(dij, R)} apart (give offsets such as 'circle' with "
                f"formation_spacing >= "
                f"{R}, or collisions=False)")
    S = c.get("sensing_radius", None)
    S = 2.0 * R if S is None else _positive("sensing_radius", S)
    if S < R:
        _fail("sensing_radius", f">= avoidance_radius = {R}, so that a body senses every body "
              "that repels it", S)
    k_near = c.get("n_nearby", None)
    # capped at n - 1: a body never senses more bodies than there are others
    k_near = min(n - 1, 12) if k_near is None else \
        min(n - 1, _int("n_nearby", k_near, 0))
    if k_near > MAX_NEARBY_SLOTS:  # n_agents * k_near slots of 4 floats in each step's obs
        _fail("n_nearby", f"at most {MAX_NEARBY_SLOTS} slots after the cap at n_agents - 1 = "
              f"{n - 1}", c["n_nearby"])
    k_obs = c.get("n_obstacle_slots", None)
    k_obs = min(len(obstacles), 4) if k_obs is None else \
        _int("n_obstacle_slots", k_obs, 0, MAX_OBSTACLE_SLOTS)

    # time, speeds, reference motion
    dt = _positive("dt", c.get("dt", 0.05))
    if dt < MIN_DT:
        _fail("dt", f"a step >= {MIN_DT:g} (below it a step's motion underflows, and render_fps = "
              "1 / dt overflows)", dt)
    max_steps = _int("max_steps", c.get("max_steps", 400), 1, MAX_STEPS)
    v_max = _positive("v_max", c.get("v_max", 1.0))
    w_max = _positive("w_max", c.get("w_max", 1.0))
    # keep every state, observation and reward finite: bounded reach and turn per step
    if v_max * dt * max_steps > WORLD_LIMIT:
        _fail("v_max", f"v_max * dt * max_steps <= {WORLD_LIMIT:g} (a body's reach in an episode)",
              v_max)
    if w_max * dt > 1e3:
        _fail("w_max", "w_max * dt <= 1000 rad (the turn in one step)", w_max)
    v_c = _vec3("v_c", c.get("v_c", (0.0, 0.0, 0.0)))
    w_c = _vec3("w_c", c.get("w_c", (0.0, 0.0, 0.0)))
    if planar and (v_c[2] != 0 or w_c[0] != 0 or w_c[1] != 0):
        _fail("v_c/w_c", "planar reference motion (v_c[2] = 0, w_c = (0, 0, w))",
              (v_c.tolist(), w_c.tolist()))

    # reward and metrics
    mode = _name("reward_mode", c.get("reward_mode", "potential"), REWARD_MODES)

    # initial poses
    init = _name("init", c.get("init", "lattice"), INIT_NAMES)
    init_spacing = _positive("init_spacing", c.get("init_spacing", 1.0))
    jitter = _positive("init_jitter", c.get("init_jitter", 0.25), allow_zero=True)
    if jitter >= 0.5:
        _fail("init_jitter", "a fraction of init_spacing in [0, 0.5)", jitter)
    if init == "lattice" and init_spacing * (1.0 - 2.0 * jitter) <= r:
        _fail("init_spacing", f"init_spacing * (1 - 2 init_jitter) > collision_radius = {r}, so "
              "that initial bodies never overlap", init_spacing)
    fill = _positive("init_fill", c.get("init_fill", 0.1))
    if fill > 1 or n / fill > 1e7:
        _fail("init_fill", f"a fraction in [n_agents / 1e7, 1] = [{n / 1e7:g}, 1] (lattice sites "
              "are ceil(n_agents / init_fill))", fill)
    att = _positive("init_attitude", c.get("init_attitude", math.pi / 4), allow_zero=True)
    if att > math.pi:
        _fail("init_attitude", "a maximal angle in [0, pi]", att)
    centre = _vec3("init_center", c.get("init_center", (0.0, 0.0, 0.0)))
    if planar and centre[2] != 0:
        _fail("init_center", "z = 0 in the planar variant", centre.tolist())

    cfg = Config(
        n_agents=n, graph=graph, graph_weight=weight, constraints=m_arr, planar=planar,
        obstacles=obstacles, offsets=offsets, formation_spacing=spacing, collision_radius=r,
        avoidance_radius=R, collisions=collisions, sensing_radius=S, n_nearby=k_near,
        n_obstacle_slots=k_obs, dt=dt, max_steps=max_steps, v_max=v_max, w_max=w_max, v_c=v_c,
        w_c=w_c, c_att=_positive("c_att", c.get("c_att", 1.0), allow_zero=True),
        reward_mode=mode,
        log_progress_c=_positive("log_progress_c", c.get("log_progress_c", 1e-3)),
        reward_scale=_positive("reward_scale", c.get("reward_scale", 1.0)),
        effort_weight=_positive("effort_weight", c.get("effort_weight", 0.0), allow_zero=True),
        collision_penalty=_positive("collision_penalty", c.get("collision_penalty", 100.0),
                                    allow_zero=True, limit=_PENALTY_LIMIT),
        u_cap=_positive("u_cap", c.get("u_cap", 100.0), limit=_PENALTY_LIMIT),
        eps_p=_positive("eps_p", c.get("eps_p", 0.1)),
        eps_R=_positive("eps_R", c.get("eps_R", 0.05)),
        init=init, init_center=centre, init_spacing=init_spacing, init_fill=fill,
        init_radius=_positive("init_radius", c.get("init_radius", 4.0)), init_jitter=jitter,
        init_attitude=att, scenario=scenario,
    )
    # a config on which every reset would fail is refused here, where that can be decided
    # without drawing (issue 7 item 18); the rest is said at reset
    from .core.initial import lattice_sites, start_problem

    sites = lattice_sites(cfg) if init == "lattice" else None
    problem = start_problem(cfg, sites)
    if problem is not None:
        raise ValueError(f"config: {problem}")
    for arr in (m_arr, obstacles, offsets, v_c, w_c, centre):
        arr.setflags(write=False)
    # kept for BatchSim, which would otherwise search them again (0.7 s at 100,000 bodies and
    # 2,000 obstacles); read-only, as the fields they derive from
    if sites is not None:
        sites.setflags(write=False)
    object.__setattr__(cfg, "_lattice_sites", sites)
    # a copy: replace() starts from these, which the caller may change after this returns
    object.__setattr__(cfg, "_raw", {k: _snapshot(v) for k, v in raw.items()})
    return cfg


def _snapshot(value):
    """A copy of a given field value that later changes to ``value`` do not reach. A large
    numeric nested list (a weight matrix) becomes a read-only array: deepcopy of a 1,000 x
    1,000 one took 0.24 s, 6x what validating it takes; build_config reads both alike."""
    if isinstance(value, list) and len(value) and isinstance(value[0], (list, tuple)) and \
            len(value) * len(value[0]) > 10_000:
        try:
            arr = np.array(value)
        except ValueError:  # ragged: validation will have refused it, or keeps it as it is
            arr = None
        if arr is not None and arr.dtype.kind in "iuf":
            arr.setflags(write=False)
            return arr
    return copy.deepcopy(value)


def _closest_offsets(d, radius):
    """``(i, j, |d_i - d_j|)`` of the closest pair nearer than ``radius``, or ``(-1, -1, inf)``:
    all pairs for small formations, the core's grid search (no n x n matrix) for large ones."""
    n = d.shape[0]
    if n <= 2048:
        dd = np.linalg.norm(d[:, None] - d[None], axis=-1)
        dd[np.arange(n), np.arange(n)] = np.inf
        i, j = np.unravel_index(np.argmin(dd), dd.shape)
        return (int(i), int(j), float(dd[i, j])) if dd[i, j] < radius else (-1, -1, math.inf)
    from .core.neighbours import closest_pair

    i, j, d2 = closest_pair(np.ascontiguousarray(d), float(radius))
    return int(i), int(j), math.sqrt(d2)


def _obstacles(obs, planar):
    if isinstance(obs, dict):
        if set(obs) != {"centres", "radii"}:
            _fail("obstacles", "a dict with keys 'centres' (K x 3) and 'radii' (K,)", obs)
        cen = _floats(obs["centres"])
        rad = _floats(obs["radii"])
        if cen is not None and cen.shape == (3,):
            cen = cen[None]  # one obstacle
        if cen is None or cen.ndim != 2 or cen.shape[1] != 3:
            _fail("obstacles", "real 'centres' of shape (K, 3)", obs)
        if rad is None or rad.ndim > 1:
            _fail("obstacles", "real 'radii' of shape (K,)", obs)
        rad = rad.reshape(-1)
        if cen.shape[0] != rad.shape[0]:
            _fail("obstacles", "as many radii as centres", obs)
        arr = np.concatenate([cen, rad[:, None]], axis=1)
    else:
        arr = _floats(obs)
        if arr is None:
            _fail("obstacles", "rows (x, y, z, radius)", obs)
        arr = arr.reshape(0, 4) if arr.size == 0 else arr
    if arr.ndim != 2 or arr.shape[1] != 4:
        _fail("obstacles", "rows (x, y, z, radius) or {'centres': ..., 'radii': ...}", obs)
    if not np.all(np.abs(arr) <= WORLD_LIMIT) or np.any(arr[:, 3] <= 0):
        _fail("obstacles", f"finite centres and radii > 0, of magnitude <= {WORLD_LIMIT:g}", obs)
    if planar and np.any(arr[:, 2] != 0):
        _fail("obstacles", "centres in the plane z = 0 in the planar variant", obs)
    return np.ascontiguousarray(arr)


def _offsets(spec, n, spacing, planar):
    if isinstance(spec, str):
        if spec not in OFFSET_NAMES:
            _fail("offsets", f"one of {OFFSET_NAMES} or an n x 3 array", spec)
        d = np.zeros((n, 3))
        if spec == "circle":
            # adjacent bodies exactly `spacing` apart on a circle in the xy-plane
            rad = spacing / (2.0 * math.sin(math.pi / n)) if n > 2 else spacing / 2.0
            ang = 2.0 * math.pi * np.arange(n) / n
            d[:, 0] = rad * np.cos(ang)
            d[:, 1] = rad * np.sin(ang)
        elif spec == "lattice":
            # square lattice in the xy-plane, row-major on ceil(sqrt(n)) columns (matches "grid")
            cols = int(math.ceil(math.sqrt(n)))
            idx = np.arange(n)
            d[:, 0] = spacing * (idx % cols)
            d[:, 1] = spacing * (idx // cols)
            d[:, :2] -= d[:, :2].mean(axis=0)
        return np.ascontiguousarray(d)
    d = _floats(spec)
    if d is None or d.shape != (n, 3) or not np.all(np.abs(d) <= WORLD_LIMIT):
        _fail("offsets", f"a finite {n} x 3 array (or one of {OFFSET_NAMES})", spec)
    if planar and np.any(d[:, 2] != 0):
        _fail("offsets", "z = 0 in the planar variant", spec)
    return np.ascontiguousarray(d)
