"""One evaluation harness for every policy, scripted or learned (SPEC 7), and its CLI.

``evaluate(scenario, policy, seeds)`` runs one episode per seed on
``envs.rigid_body_sync_v0.parallel_env(scenario, **overrides)`` (``reset(seed=s)``, the policy's
``reset()``, then ``act(observations, infos)`` until the episode ends) and returns an
:class:`EvalResult`: one row of metrics per episode (:mod:`baselines.episode_metrics`) and their
aggregate. Deterministic given the seeds (and a deterministic policy). ``results_table`` runs
several scenarios x policies into one markdown table.

CLI::

    python -m baselines.evaluate --scenario sync --policy passivity --episodes 50 --seed 0 \\
        --out runs/sync [--resume | --overwrite] [--gif] [--override max_steps=200 ...] \\
        [--gain k_p=2 ...]
    python -m baselines.evaluate --scenario crowd --policy all --episodes 20 --out runs/crowd
    python -m baselines.evaluate --table --episodes 50 --out docs/results
    python -m baselines.evaluate --scenario crowd --policy avoidance --episodes 500 \
        --workers 32 [--ray-address ADDR]   # Ray workers (the rllib extra; docs/SCALE.md)

One scenario and one policy write into ``--out``: ``run.json`` (what ran) first, then each
episode's row of ``episodes.csv`` and its ``series/seed_<s>.npz`` as it finishes, then
``summary.json``, ``series.npz`` and the plots. Several (``--policy all``, repeated
``--scenario``/``--policy``, ``--table``) write ``OUT/run.json`` (what ran), each pair into
``OUT/<scenario>/<policy>/`` (names made safe path components) and the table into
``OUT/results.md`` and ``OUT/results.json``. A policy that refuses the scenario (``ValueError``)
is reported as not applicable.

``--out`` is checked before any episode runs and a non-empty one is refused, unless
``--overwrite`` (deletes an earlier run of this tool there first; refused if the directory holds
anything else) or ``--resume`` (continues the same run, marked by its ``run.json``: keeps the
episodes already in ``episodes.csv`` and runs only the missing seeds; the summary is the one an
uninterrupted run gives). Bad arguments, gains included, exit 2 with one line on stderr.
"""
from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import time

import numpy as np

from .base import Policy, PolicyInputError
from .cli import literal, reader_gone, run_main
from .episode_log import RUN_LAYOUT, EpisodeLog, open_run_dir, run_identity
from .episode_metrics import EpisodeRecorder, aggregate, summarize
from .eval_result import GIF_CODE, PLOT_CODE, EvalResult  # noqa: F401
from .output import (  # noqa: F401
    OutputError,
    file_sha256,
    prepare_out_dir,
    releases_out_locks,
    safe_component,
)
from .report import (
    NotApplicable,
    markdown_table,
    plain,
    progress_line,
    strict_json,
    write_text,
)

#: what ``run.json`` of a table (``--table``, several pairs) names as its tool
TABLE_TOOL = "baselines.evaluate --table"
#: the files of a table: its own, then each pair's run in ``<scenario>/<policy>/``
TABLE_LAYOUT = ("run.json", "results.md", "results.json", ".tmp-*") + \
    tuple("*/*/" + p for p in RUN_LAYOUT)

#: config fields copied into every result (what a reader needs to interpret the numbers)
_CONFIG_KEYS = ("n_agents", "dt", "max_steps", "eps_p", "eps_R", "collisions", "planar",
                "collision_radius", "avoidance_radius", "u_cap")


# ---------------------------------------------------------------------- harness
class PolicyNotApplicable(ValueError):
    """The policy refused the scenario's env (an assumption of SPEC 3/5 does not hold)."""


def resolve_policy(policy, env, gains: dict | None = None):
    """A policy object for ``env`` from a name (``baselines.make``), a factory ``env -> policy``
    (a :class:`baselines.base.Policy` subclass is one), an object with ``act`` (and optionally
    ``reset``), or a
    ``"pkg.module:attr"`` string naming a factory or object (how the CLI reaches policies outside
    the registry, e.g. learned ones). ``TypeError`` for a factory that builds no policy and for a
    :class:`baselines.base.Policy` that does not implement ``act`` (the base class itself)."""
    gains = dict(gains or {})
    spec = policy
    if isinstance(policy, str) and ":" in policy:
        policy = load_object(policy)
    elif isinstance(policy, str):
        from . import make  # lazily: the registry lives in baselines/__init__.py

        return make(policy, env, **gains)
    if isinstance(policy, type):
        _refuse_abstract(spec, policy)  # before building: not "not applicable" from check_env
    if isinstance(policy, type) or (callable(policy) and not hasattr(policy, "act")):
        try:
            built = policy(env, **gains)
        except TypeError as err:  # its own, or a callable that is no factory env -> policy
            raise TypeError(f"evaluate: policy factory {_key(spec)!r} raised TypeError when "
                            f"called as factory(env{', **gains' if gains else ''}): "
                            f"{err}") from None
        if not callable(getattr(built, "act", None)):
            raise TypeError(f"evaluate: policy factory {_key(policy)!r} returned a "
                            f"{type(built).__name__}, not an object with act(observations, "
                            "infos)")
        _refuse_abstract(spec, type(built))
        return built
    if hasattr(policy, "act"):
        if gains:
            raise ValueError("evaluate: gains apply to a policy name or factory, not to a "
                             f"built policy object; got gains {sorted(gains)}")
        _refuse_abstract(spec, type(policy))
        return policy
    raise TypeError(f"evaluate: policy must be a name, a factory env -> policy, or an object "
                    f"with act(observations, infos); got {type(policy).__name__}")


def spec_source(spec: str) -> str:
    """What a ``"pkg.module:attr"`` policy was loaded from, for a run's identity: the spec and
    the SHA-256 of its module's file (two specs, or one module edited, whose policies share a
    name are two runs, which a resume must not mix)."""
    path = getattr(sys.modules.get(spec.split(":", 1)[0]), "__file__", None)
    digest = file_sha256(path) if path else None
    return spec if digest is None else f"{spec} (module sha256 {digest})"


def _refuse_abstract(spec, cls) -> None:
    """``TypeError`` naming ``spec`` if ``cls`` is a :class:`baselines.base.Policy` whose ``act``
    computes nothing (:meth:`~baselines.base.Policy.implements_act`): refused when resolved, not
    at its first step."""
    if issubclass(cls, Policy) and not cls.implements_act():
        raise TypeError(f"evaluate: policy {_key(spec)!r} is abstract: {cls.__module__}."
                        f"{cls.__qualname__} does not implement act (a baselines.base.Policy "
                        f"must override one of {', '.join(cls.ACT_METHODS)})")


def load_object(spec: str):
    """The object ``attr`` of module ``pkg.module`` from ``"pkg.module:attr"``."""
    import importlib

    module, _, attr = spec.partition(":")
    if not module or not attr:
        raise KeyError(f"policy {spec!r}: expected 'pkg.module:attr'")
    try:
        obj = importlib.import_module(module)
    except ImportError as err:
        raise KeyError(f"policy {spec!r}: cannot import module {module!r} ({err})") from None
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise KeyError(f"policy {spec!r}: module {module!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    return obj


def policy_label(policy, obj) -> str:
    if isinstance(policy, str) and ":" not in policy:
        return policy
    return str(getattr(obj, "name", None) or type(obj).__name__)


def run_episode(env, policy, seed: int, keep_poses: bool = False):
    """One episode from ``reset(seed=seed)`` to its end; returns its
    :class:`baselines.episode_metrics.EpisodeSeries`."""
    observations, infos = env.reset(seed=int(seed))
    if hasattr(policy, "reset"):
        policy.reset()
    rec = EpisodeRecorder(env, seed, keep_poses=keep_poses)
    rec.sample(infos)
    while env.agents:
        actions = policy.act(observations, infos)
        observations, _, _, _, infos = env.step(actions)
        rec.sample(infos)
    return rec.finish()


def checked_seeds(seeds, *, sized: bool = False):
    """``seeds`` as distinct ints >= 0, each checked before it is used (``ValueError`` naming
    it; a seed given twice would be one episode counted twice, its series file written twice);
    a ``range`` stays a range and an iterator stays lazy (never a list of a billion seeds), unless
    ``sized`` asks for something that has a length and answers ``in``."""
    from envs.rigid_body_sync import check_seed

    if isinstance(seeds, range):
        if len(seeds) and min(seeds[0], seeds[-1]) < 0:
            check_seed(min(seeds[0], seeds[-1]), "evaluate", allow_none=False)
    elif hasattr(seeds, "__len__") or sized:
        seeds = list(_distinct(s for s in seeds))
    else:
        it = iter(seeds)
        for first in it:  # at least one: lazily checked from here
            return _distinct(itertools.chain([first], it))
        seeds = []
    if not len(seeds):
        raise ValueError("evaluate: seeds is empty; give at least one seed")
    return seeds


def _distinct(seeds):
    """The checked seeds of ``seeds``, in order; ``ValueError`` at the first given again."""
    from envs.rigid_body_sync import check_seed

    seen = {}
    for k, s in enumerate(seeds):
        s = check_seed(s, "evaluate", allow_none=False)
        if s in seen:
            raise ValueError(f"evaluate: seed {s} is given twice (seeds[{seen[s]}] and "
                             f"seeds[{k}]); each seed is one episode")
        seen[s] = k
        yield s


@releases_out_locks
def evaluate(scenario: str, policy, seeds, *, overrides: dict | None = None,
             gains: dict | None = None, record: bool = True, keep_poses: int = 1,
             progress: bool = False, label: str | None = None, out: str | None = None,
             resume: bool = False, overwrite: bool = False, workers: int | None = None,
             ray_address: str | None = None, source: str | None = None) -> EvalResult:
    """Run ``policy`` for one episode per seed of ``seeds`` on ``scenario`` with config
    ``overrides``; SPEC 7 metrics per episode and over episodes. ``source``: what the policy
    was loaded from, where its name does not say (a learned policy's file digest): part of the
    run's identity, so a resume after the file changed is refused.

    ``policy``: a name for ``baselines.make(name, env, **gains)``, a factory ``env -> policy``, an
    object with ``act(observations, infos) -> actions`` (its ``reset()``, if any, is called before
    every episode), or ``"pkg.module:attr"`` naming one of those. ``seeds``: integers >= 0, drawn
    lazily (a range or an iterator is never listed). ``record`` keeps every episode's time series
    (for plots); the first ``keep_poses`` episodes also keep their poses. ``progress`` prints a
    line per episode to stderr. A policy that does not fit the env raises
    :class:`PolicyNotApplicable` (a ``ValueError``) with its reason before any episode runs.

    ``out``: a directory, checked before any episode runs (``OutputError`` if it is a file, not
    writable, or not empty without ``overwrite`` or ``resume``), that gets each episode's row and
    series as it finishes (:class:`EpisodeLog`); with ``resume`` the seeds already there are read
    back, not run. :meth:`EvalResult.save` then writes the summary and plots there.

    ``workers``: run the episodes on that many Ray workers (:mod:`baselines.parallel`; a local
    Ray unless one is running or ``ray_address`` names a cluster); the result is the serial
    one, bit for bit, and each row is written as its episode finishes, in the order they finish.
    """
    if source is not None and not isinstance(source, str):
        raise TypeError(f"evaluate: source must be a string (what the policy was loaded from) "
                        f"or None, got {type(source).__name__} {source!r}")
    return _evaluate(scenario, policy, seeds, overrides=overrides, gains=gains, record=record,
                     keep_poses=keep_poses, progress=progress, label=label,
                     out_for=None if out is None else (lambda name: out), resume=resume,
                     overwrite=overwrite, workers=workers, ray_address=ray_address,
                     source=source)


def _evaluate(scenario, policy, seeds, *, overrides, gains, record, keep_poses, progress, label,
              out_for, resume, overwrite, workers=None, ray_address=None,
              source=None) -> EvalResult:
    """:func:`evaluate`, with the output directory ``out_for(policy label)`` (a table names it
    after the policy, known only once the policy is built)."""
    from envs import rigid_body_sync_v0

    from .parallel import check_workers

    check_workers(workers, ray_address)
    if isinstance(keep_poses, (bool, np.bool_)) or not isinstance(keep_poses, (int, np.integer)) \
            or keep_poses < 0:
        raise ValueError(f"evaluate: keep_poses must be an integer >= 0 (how many of the first "
                         f"episodes keep their poses), got {keep_poses!r}")
    seeds = checked_seeds(seeds, sized=resume)
    total = len(seeds) if hasattr(seeds, "__len__") else None
    overrides = dict(overrides or {})
    gains = dict(gains or {})
    env = rigid_body_sync_v0.parallel_env(scenario, **overrides)
    try:
        try:
            pol = resolve_policy(policy, env, gains)
        except PolicyInputError:
            raise  # bad input (a gain, a policy file), whatever the env
        except ValueError as err:
            raise PolicyNotApplicable(str(err)) from err
        name = label or policy_label(policy, pol)
        cfg = env.unwrapped.config
        out = None if out_for is None else out_for(name)
        if source is None and isinstance(policy, str) and ":" in policy:
            source = spec_source(policy)
        identity = run_identity(scenario, name, overrides, gains, source)
        log = None if out is None else EpisodeLog(out, identity, seeds, overwrite=overwrite,
                                                  resume=resume)
        if workers is not None:
            rows, series, ran = _run_parallel(scenario, policy, seeds, overrides, gains, log,
                                              cfg, record, keep_poses, progress, name, total,
                                              workers, ray_address)
        else:
            rows, series, ran = _run_serial(env, pol, seeds, log, cfg, record, keep_poses,
                                            progress, f"{scenario}/{name}", total)
    finally:
        env.close()
    config = {k: plain(getattr(cfg, k)) for k in _CONFIG_KEYS}
    config["horizon"] = cfg.max_steps * cfg.dt
    config["obstacles"] = int(np.asarray(cfg.obstacles).reshape(-1, 4).shape[0])
    return EvalResult(scenario=scenario, policy=name, seeds=ran,
                      overrides={k: plain(v) for k, v in overrides.items()}, rows=rows,
                      summary=aggregate(rows), config=config, series=series, cfg=cfg,
                      gains={k: plain(v) for k, v in gains.items()}, out=out,
                      fresh=len(rows) if log is None else log.added, source=source)


def _run_serial(env, pol, seeds, log, cfg, record, keep_poses, progress, tag, total) -> tuple:
    """The episodes of :func:`_evaluate` one after the other on ``env``; ``(rows, series,
    seeds)``."""
    rows, series, ran = [], [], []
    for k, seed in enumerate(seeds):
        t0 = time.perf_counter()
        done = _logged(log, seed, k, record, keep_poses)
        if done is not None:
            row, s = done
        else:
            s = run_episode(env, pol, seed, keep_poses=record and k < keep_poses)
            row = summarize(s, cfg)
            if log is not None:
                log.add(row, s if record else None)
        rows.append(row)
        ran.append(seed)
        if record:
            series.append(s)
        if progress:
            note = " (from episodes.csv)" if done is not None else ""
            print(progress_line(tag, k, total, row, time.perf_counter() - t0) + note,
                  file=sys.stderr, flush=True)
    return rows, series, ran


def _logged(log, seed: int, k: int, record: bool, keep_poses: int):
    """``(row, series or None)`` of the ``k``-th seed if ``log`` holds it (its poses dropped
    unless ``k < keep_poses``), else ``None``."""
    done = None if log is None else log.get(seed, record)
    if done is not None and done[1] is not None and k >= keep_poses:
        done[1].positions = done[1].rotations = None
    return done


def _run_parallel(scenario, policy, seeds, overrides, gains, log, cfg, record, keep_poses,
                  progress, name, total, workers, ray_address) -> tuple:
    """The episodes of :func:`_evaluate` on ``workers`` Ray workers: seeds already in ``log`` are
    read back, the others run remotely and are logged as they finish; ``(rows, series, seeds)``
    in seed order, as the serial loop gives them."""
    from .parallel import run_seeds

    got = {}  # k -> (seed, row, series)
    t0 = time.perf_counter()

    def finish(k, seed, row, s, note=""):
        got[k] = (seed, row, s if record else None)
        if progress:
            print(progress_line(f"{scenario}/{name}", len(got) - 1, total, row,
                                time.perf_counter() - t0) + note, file=sys.stderr, flush=True)

    def jobs():
        for k, seed in enumerate(seeds):
            done = _logged(log, seed, k, record, keep_poses)
            if done is None:
                yield k, seed, record and k < keep_poses
            else:
                finish(k, seed, *done, " (from episodes.csv)")

    for k, seed, s in run_seeds(scenario, policy, overrides, gains, jobs(), workers,
                                ray_address):
        row = summarize(s, cfg)
        if log is not None:
            log.add(row, s if record else None)
        finish(k, seed, row, s)
    order = sorted(got)
    return ([got[k][1] for k in order], [got[k][2] for k in order] if record else [],
            [got[k][0] for k in order])


def policy_names() -> list:
    """Every registered policy name (``baselines.POLICIES``)."""
    from . import POLICIES

    return [p if isinstance(p, str) else getattr(p, "name", str(p)) for p in POLICIES]


# ---------------------------------------------------------------------- tables
@releases_out_locks
def results_table(scenarios=None, policies=None, *, episodes: int = 50, seed: int = 0,
                  overrides: dict | None = None, gains: dict | None = None,
                  out: str | None = None, plots: bool = True, gif: bool = False,
                  progress: bool = True, keep_series: bool = False, resume: bool = False,
                  overwrite: bool = False, workers: int | None = None,
                  ray_address: str | None = None) -> tuple:
    """Evaluate every policy on every scenario (default: all of both) over seeds
    ``seed .. seed + episodes - 1``. Returns ``(markdown, results)`` with ``results`` a list of
    :class:`EvalResult` and :class:`NotApplicable`. Policy names and ``gains`` are checked
    before anything runs. With ``out`` (checked first; ``resume`` only continues a table with the
    same scenarios, policies, overrides and gains, ``overwrite`` only replaces a table and
    nothing else): ``out/run.json`` (what ran), each pair into ``out/<scenario>/<policy>/``
    (safe path components, made unique), the table into ``out/results.md`` and
    ``out/results.json``; the time series are then dropped from memory unless ``keep_series``
    (``series.npz`` has them). ``workers``/``ray_address``: as in :func:`evaluate`."""
    from envs import SCENARIOS

    from .parallel import check_workers

    check_workers(workers, ray_address)  # before run.json marks out as this table's
    scenarios = list(SCENARIOS) if not scenarios else list(scenarios)
    policies = policy_names() if not policies or "all" in policies else list(policies)
    seeds = checked_seeds(range(seed, seed + episodes))
    check_policies(policies, gains or {})
    if out is not None:  # every name and override, before run.json marks out as this table's
        _check_pairs(scenarios, policies, overrides or {}, gains or {})
        identity = json.loads(strict_json({
            "tool": TABLE_TOOL, "scenarios": scenarios, "policies": [_key(p) for p in policies],
            "overrides": overrides or {}, "gains": gains or {}}))
        open_run_dir(out, identity, TABLE_LAYOUT, overwrite=overwrite, resume=resume)
    used = set()  # pair directories taken, so that two equal safe names do not share one
    results = []
    for sc in scenarios:
        # the pair's directory is named after the policy's label, known once it is built
        out_for = None if out is None else \
            (lambda label, sc=sc: _unique_dir(out, (sc, label), used))
        for name in policies:
            try:
                res = _evaluate(sc, name, seeds, overrides=overrides, gains=gains,
                                record=out is not None, keep_poses=1, progress=progress,
                                label=None, out_for=out_for, resume=resume,
                                overwrite=overwrite, workers=workers, ray_address=ray_address)
            except PolicyNotApplicable as err:
                if progress:
                    print(f"[{sc}/{name}] not applicable: {err}", file=sys.stderr, flush=True)
                results.append(NotApplicable(sc, name, str(err)))
                continue
            results.append(res)
            # a resumed entry that ran nothing keeps the files of its last whole save
            kept = (out is not None and resume and res.fresh == 0
                    and res.saved_in(res.out, plots, gif))
            if out is not None and not kept:
                try:
                    res.save(res.out, plots=plots, gif=gif)
                except RuntimeError as err:  # gif without a renderer: keep the rest
                    print(f"[{sc}/{name}] gif skipped: {err}", file=sys.stderr, flush=True)
            if out is not None and not keep_series:
                res.series = []
    md = markdown_table(results, overrides=overrides)
    if out is not None:
        write_text(os.path.join(out, "results.md"), md)
        data = [r.to_dict() if isinstance(r, EvalResult) else vars(r) for r in results]
        write_text(os.path.join(out, "results.json"),
                   strict_json(data, indent=2) + "\n")
    return md, results


def check_policies(policies, gains: dict) -> None:
    """Each registry name of ``policies`` known and ``gains`` right for each policy class
    (:meth:`baselines.base.Policy.check_gains`): ``KeyError`` or ``ValueError`` before any
    episode runs. Factories and ``pkg.module:attr`` names are checked when built."""
    import baselines

    for p in policies:
        if isinstance(p, str) and ":" not in p and p not in baselines.POLICIES:
            raise KeyError(f"unknown policy {p!r}; expected one of {list(baselines.POLICIES)}")
        cls = baselines.POLICIES[p] if isinstance(p, str) and ":" not in p else p
        if isinstance(cls, type) and hasattr(cls, "check_gains"):
            cls.check_gains(gains)


def _check_pairs(scenarios, policies, overrides: dict, gains: dict) -> None:
    """Build each scenario's env with ``overrides`` and each policy on it, as a table will:
    an unknown scenario, a bad override or a factory that builds no policy raises
    (``KeyError``, ``ValueError``, ``TypeError``) before any output; a pair whose policy does
    not fit its env is a row of the table, not an error."""
    from envs import rigid_body_sync_v0

    for sc in scenarios:
        env = rigid_body_sync_v0.parallel_env(sc, **overrides)
        try:
            for p in policies:
                try:
                    resolve_policy(p, env, gains)
                except PolicyInputError:
                    raise
                except ValueError:  # not applicable here: the table says so
                    pass
        finally:
            env.close()


def _key(policy) -> str:
    """How ``run.json`` of a table names ``policy`` (a name, or a factory's name)."""
    if isinstance(policy, str):
        return policy
    return str(getattr(policy, "name", None) or getattr(policy, "__name__", None)
               or type(policy).__name__)


def _unique_dir(root: str, names: tuple, used: set) -> str:
    """``root/<name>/...`` with each name a safe path component (:func:`safe_component`), and a
    ``-2``, ``-3``, ... suffix if another pair of this table already took it."""
    path = os.path.join(root, *(safe_component(n) for n in names))
    candidate, k = path, 1
    while candidate in used:
        k += 1
        candidate = f"{path}-{k}"
    used.add(candidate)
    return candidate


# ---------------------------------------------------------------------- CLI
def parse_assignments(items, what: str, numbers: bool = False) -> dict:
    """``["key=value", ...]`` -> dict; values read as Python literals, else kept as strings, or
    with ``numbers`` refused (``ValueError``) unless a real number or ``None``."""
    out = {}
    for item in items or []:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--{what}: expected key=value, got {item!r}")
        value = literal(text)
        if numbers and value is not None and (isinstance(value, bool) or
                                              not isinstance(value, (int, float))):
            raise ValueError(f"--{what} {key.strip()}: expected a real number, got {text!r}")
        out[key.strip()] = value
    return out


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line (the usage is in ``--help``)."""

    def error(self, message):
        self.exit(2, f"error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    from envs import SCENARIOS

    p = _Parser(
        prog="python -m baselines.evaluate",
        description="Evaluate policies on rigid_body_sync_v0 scenarios (SPEC 7 metrics).",
        epilog=f"scenarios: {', '.join(SCENARIOS)}. policies: {', '.join(policy_names())}, "
               "or pkg.module:factory. Exit status: 0 done, 1 policy not applicable, 2 bad "
               "arguments or output directory (one line on stderr), 130 interrupted, 141 the "
               "reader of stdout went away (| head).")
    p.add_argument("--scenario", action="append", metavar="NAME",
                   help="scenario name (repeatable; default: sync, with --table: all)")
    p.add_argument("--policy", action="append", metavar="NAME",
                   help="policy name, 'all', or pkg.module:factory (repeatable; required "
                        "without --table; with --table default: all)")
    p.add_argument("--episodes", type=int, default=10,
                   help="episodes (seeds) per pair (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0,
                   help="first seed, an integer >= 0; episodes use seed, seed+1, ... "
                        "(default: %(default)s)")
    p.add_argument("--out", metavar="DIR",
                   help="output directory, refused if not empty (default: none, nothing is "
                        "written)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out: keep its episodes, run the missing seeds")
    p.add_argument("--overwrite", action="store_true",
                   help="delete the earlier run of this tool in --out first (refused if --out "
                        "holds anything else)")
    p.add_argument("--gif", action="store_true", help="also write an animation of one episode")
    p.add_argument("--override", action="append", metavar="KEY=VALUE",
                   help="config override, e.g. max_steps=200 or graph=complete (repeatable)")
    p.add_argument("--gain", action="append", metavar="KEY=VALUE",
                   help="policy gain passed to baselines.make, a number (repeatable)")
    p.add_argument("--table", action="store_true",
                   help="every (scenario, policy) pair into OUT/results.md")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="run the episodes on N Ray workers (the rllib extra; results as serial)")
    p.add_argument("--ray-address", default=None, metavar="ADDR",
                   help="with --workers: the Ray cluster to join (default: a local Ray)")
    return p


#: most episodes a command line runs (a range beyond sys.maxsize has no len())
MAX_EPISODES = 10**9


def _usage_error(args) -> str | None:
    """The first thing wrong with parsed ``args`` that needs no simulation, or ``None``."""
    if not 1 <= args.episodes <= MAX_EPISODES:
        return f"--episodes must be in [1, {MAX_EPISODES}], got {args.episodes}"
    if args.seed < 0:
        return f"--seed must be an integer >= 0, got {args.seed}"
    if args.resume and args.overwrite:
        return "give --resume or --overwrite, not both"
    if (args.resume or args.overwrite) and args.out is None:
        return "--resume and --overwrite need --out"
    if args.gif and args.out is None:
        return "--gif needs --out (the GIF is written there)"
    if not args.policy and not args.table:
        return "give --policy NAME (or 'all'), or --table"
    if args.workers is not None and args.workers < 1:
        return f"--workers must be an integer >= 1, got {args.workers}"
    if args.ray_address is not None and args.workers is None:
        return "--ray-address needs --workers N"
    return None


@releases_out_locks  # one lock over the run and its save: none between them
def main(argv=None) -> int:
    from .output import plots_need

    args = build_parser().parse_args(argv)
    problem = _usage_error(args) or plots_need(args.out is not None and not args.no_plots)
    if problem is None:
        try:
            overrides = parse_assignments(args.override, "override")
            gains = parse_assignments(args.gain, "gain", numbers=True)
        except ValueError as err:
            problem = str(err)
    if problem is not None:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    scenarios = args.scenario or ([] if args.table else ["sync"])
    policies = args.policy or []
    progress = not args.quiet
    single = not args.table and len(scenarios) == 1 and len(policies) == 1 \
        and policies[0] != "all"
    where = {"out": args.out, "resume": args.resume, "overwrite": args.overwrite,
             "workers": args.workers, "ray_address": args.ray_address}
    try:
        if single:
            seeds = range(args.seed, args.seed + args.episodes)
            try:
                res = evaluate(scenarios[0], policies[0], seeds, overrides=overrides,
                               gains=gains, record=args.out is not None, progress=progress,
                               **where)
            except PolicyNotApplicable as err:
                print(f"{scenarios[0]} / {policies[0]}: not applicable: {err}")
                return 1
            # a resume that ran nothing keeps the files of the last whole save
            kept = args.resume and res.fresh == 0 and res.saved_in(
                args.out, not args.no_plots, args.gif)
            if args.out is not None and not kept:  # before stdout, whose reader may go
                try:
                    res.save(args.out, plots=not args.no_plots, gif=args.gif)
                except RuntimeError as err:  # gif without a renderer: keep the rest
                    print(f"gif skipped: {err}", file=sys.stderr)
            print(res.table())
            if args.out is not None:
                print(f"wrote {args.out}")
            return 0
        md, _ = results_table(scenarios, policies, episodes=args.episodes, seed=args.seed,
                              overrides=overrides, gains=gains, plots=not args.no_plots,
                              gif=args.gif, progress=progress, **where)
        print(md, end="")
        if args.out is not None:
            print(f"wrote {os.path.join(args.out, 'results.md')}")
        return 0
    except (KeyError, TypeError, ValueError) as err:  # unknown name, bad override, gain, --out
        print(f"error: {err.args[0] if isinstance(err, KeyError) and err.args else err}",
              file=sys.stderr)
        return 2
    except ImportError as err:  # --workers without Ray installed
        print(f"error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # the disk failed mid-run: finished episodes are in episodes.csv
        if reader_gone(err):  # not the disk: run_main ends quietly
            raise
        print(f"error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        if args.out is not None:
            print(f"interrupted: finished episodes are in {args.out} (continue with --resume)",
                  file=sys.stderr)
        return 130


class _CallableModule(type(sys)):
    """Lets ``baselines.evaluate(...)`` (issue 3's spelling) call :func:`evaluate` although the
    name also denotes this module, which ``python -m baselines.evaluate`` needs to stay a module."""

    def __call__(self, *args, **kwargs):
        return evaluate(*args, **kwargs)


if __name__ == "__main__":
    sys.exit(run_main(main))
else:
    sys.modules[__name__].__class__ = _CallableModule
