"""Training configs: one YAML file per shipped policy, every hyper-parameter named and checked.

A config is a nested dict; :data:`DEFAULTS` holds every key with its default (the settings that
trained well in the first probe: PPO, 32 envs, ``n_steps`` 128, batch 4096, 5 epochs, MLP
[64, 64] tanh, ``log_std_init`` -1, lr 3e-4, gamma 0.99, lambda 0.95, no entropy bonus,
``VecNormalize`` on observations and rewards, one torch thread). :func:`load_config` reads a YAML
file over the defaults, applies ``key.sub=value`` overrides and rejects unknown keys (with the
closest name), so a misspelt hyper-parameter never goes silently unused, and checks every value
against :data:`RULES` (type and range), so a bad one fails before a run writes anything.
"""
from __future__ import annotations

import copy
import difflib
import hashlib
import math
import os
from collections.abc import Callable
from typing import NamedTuple

DEFAULTS: dict = {
    "name": None,  # the shipped policy's name (defaults to the config file's stem)
    "scenario": "sync",
    "overrides": {"reward_mode": "log_progress"},  # envs.config.Config fields
    "baseline": None,  # the scripted policy it is compared with (baselines.POLICIES)
    "algo": "ppo",
    "timesteps": 20_000_000,  # agent-steps (SB3 counts every slot: envs x bodies)
    "max_minutes": None,  # stop at the first rollout end after this much wall time
    "num_envs": 32,
    "seed": 1_000_000,  # env e trains from seeded_rng(seed + e); evaluation uses seeds < seed
    "torch_threads": 1,
    "env_threads": 1,  # numba threads stepping the batch: on busy cores more threads thrash
    "residual": None,  # a baselines policy name: learn a correction on top of its action
    "residual_scale": 0.5,
    "safety_filter": False,  # train through baselines.safety.SafetyFilter
    "checkpoint_every": 2_000_000,  # agent-steps between checkpoints (0: none)
    "eval_seeds": 20,  # quick evaluation after training: seeds 0 .. eval_seeds - 1
    "vec_normalize": {"norm_obs": True, "norm_reward": True, "clip_obs": 10.0,
                      "clip_reward": 10.0},
    "ppo": {"n_steps": 128, "batch_size": 4096, "n_epochs": 5, "learning_rate": 3e-4,
            "gamma": 0.99, "gae_lambda": 0.95, "clip_range": 0.2, "ent_coef": 0.0,
            "vf_coef": 0.5, "max_grad_norm": 0.5, "target_kl": None},
    "policy": {"net_arch": [64, 64], "activation": "tanh", "log_std_init": -1.0},
}

ALGOS = ("ppo",)
ACTIVATIONS = ("tanh", "relu")


def _check_keys(cfg: dict, ref: dict, where: str) -> None:
    for key, value in cfg.items():
        if key not in ref:
            close = difflib.get_close_matches(key, list(ref), n=1)
            hint = f"; did you mean '{where}{close[0]}'?" if close else ""
            raise KeyError(f"training config: unknown key '{where}{key}'{hint} Known: "
                           f"{sorted(ref)}")
        if isinstance(ref[key], dict) and key != "overrides":
            if not isinstance(value, dict):
                raise ValueError(f"training config: '{where}{key}' must be a mapping, got "
                                 f"{value!r}")
            _check_keys(value, ref[key], f"{where}{key}.")


def merge(base: dict, update: dict) -> dict:
    """``base`` with ``update`` merged in, nested dicts key by key (``overrides`` as a whole
    mapping merged too)."""
    out = copy.deepcopy(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def parse_value(text: str):
    """A command-line value: a Python literal if it parses as one, else the string
    (:func:`baselines.cli.literal`)."""
    from baselines.cli import literal  # here: importing baselines loads numba, ~1 s

    return literal(text)


def dotted(assignments, what: str = "--set") -> dict:
    """``["ppo.learning_rate=1e-4", ...]`` as a nested dict; ``ValueError`` naming both where
    one assignment's key is a prefix of another's (``ppo=1`` and ``ppo.gamma=0.9``)."""
    out: dict = {}
    made = set()  # the dicts made here for dotted keys (a value given as a dict is not one)
    for item in assignments or ():
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"{what}: expected key=value, got {item!r}")
        node = out
        parts = key.split(".")
        for k, part in enumerate(parts[:-1]):
            if part not in node:
                node[part] = {}
                made.add(id(node[part]))
            node = node[part]
            if id(node) not in made:
                raise ValueError(f"{what} {key}: {'.'.join(parts[:k + 1])} is given a value of "
                                 "its own, so it has no keys to set")
        if id(node.get(parts[-1])) in made:
            raise ValueError(f"{what} {key}: its keys are given too ({key}.<key>=...); give "
                             "either")
        node[parts[-1]] = parse_value(value)  # given again: the last value stands
    return out


class Rule(NamedTuple):
    """What one config key may hold: ``ok(value)`` is true for the values ``expect`` names (a
    text, or a function giving it)."""

    ok: Callable[[object], bool]
    expect: str | Callable[[], str]


def _integer(lo: int, hi: int | None = None) -> Rule:
    span = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
    return Rule(lambda v: _is_int(v) and lo <= v and (hi is None or v <= hi),
                f"an integer {span}")


def _real(lo: float = -math.inf, hi: float = math.inf, *, open_lo: bool = False,
          null: bool = False) -> Rule:
    """A finite real number (int or float, not bool) from ``lo`` (excluded if ``open_lo``) to
    ``hi``; ``null``: or ``None``."""
    if lo == -math.inf:
        span = ""
    elif hi < math.inf:
        span = f" in {'(' if open_lo else '['}{lo:g}, {hi:g}]"
    else:
        span = f" {'>' if open_lo else '>='} {lo:g}"
    return Rule(lambda v: (null and v is None) or (
        _is_finite(v) and (v > lo if open_lo else v >= lo) and v <= hi),
        f"a finite number{span}" + (" or null" if null else ""))


def _one_of(options) -> Rule:
    return Rule(lambda v: isinstance(v, str) and v in options, f"one of {list(options)}")


def _policies() -> dict:
    from baselines import POLICIES  # here, not at the top: importing baselines takes ~1 s

    return POLICIES


def _learning_rate(v) -> bool:
    if isinstance(v, str) and v.startswith("linear:"):
        v = parse_value(v[7:])
    return _is_finite(v) and v > 0


_FLAG = Rule(lambda v: isinstance(v, bool), "true or false")
_POLICY = Rule(lambda v: v is None or (isinstance(v, str) and v in _policies()),
               lambda: f"null or one of {list(_policies())} (baselines.POLICIES)")

#: widest layer of the policy network
MAX_WIDTH = 1 << 14

#: every key of :data:`DEFAULTS` but ``overrides`` (checked as the env's config, by
#: ``envs.scenarios.make_config``), dotted; ranges are the libraries' meaning of the setting
RULES: dict = {
    "name": Rule(lambda v: v is None or (isinstance(v, str) and v != ""),
                 "a non-empty string or null"),
    "scenario": Rule(lambda v: isinstance(v, str), "a scenario name (envs.scenarios)"),
    "baseline": _POLICY,
    "algo": _one_of(ALGOS),
    "timesteps": _integer(1),
    "max_minutes": _real(0, open_lo=True, null=True),
    # a bound on the batch's memory (100M envs failed in numpy with a traceback)
    "num_envs": _integer(1, 1 << 16),
    # SB3 seeds numpy's legacy generator, which takes seeds below 2**32
    "seed": _integer(0, 2**32 - 1),
    # far above any machine's cores (100,000 threads crashed torch, once with a segfault)
    "torch_threads": _integer(1, 1024),
    "env_threads": _integer(1),  # numba's thread count caps it: training.train checks that
    "residual": _POLICY,
    "residual_scale": _real(0, open_lo=True),
    "safety_filter": _FLAG,
    "checkpoint_every": _integer(0),
    "eval_seeds": _integer(0),
    "vec_normalize.norm_obs": _FLAG,
    "vec_normalize.norm_reward": _FLAG,
    # clip_obs <= 0 clips every normalised observation to one value: the policy would train blind
    "vec_normalize.clip_obs": _real(0, open_lo=True),
    "vec_normalize.clip_reward": _real(0, open_lo=True),
    # the rollout's memory, n_steps x num_envs x n_agents entries, is checked by training.train
    "ppo.n_steps": _integer(1, 1 << 24),
    # SB3 asserts batch_size > 1 (advantages are normalised per mini-batch)
    "ppo.batch_size": _integer(2),
    "ppo.n_epochs": _integer(1),
    "ppo.learning_rate": Rule(_learning_rate, "a finite number > 0 or 'linear:<start>' (decays "
                                              "from start > 0 to 0 over timesteps)"),
    "ppo.gamma": _real(0, 1),  # also VecNormalize's discount of the reward normaliser
    "ppo.gae_lambda": _real(0, 1),
    "ppo.clip_range": _real(0, open_lo=True),
    "ppo.ent_coef": _real(0),
    "ppo.vf_coef": _real(0),
    "ppo.max_grad_norm": _real(0, open_lo=True),
    "ppo.target_kl": _real(0, open_lo=True, null=True),
    # a width of 16,384 is a GB a layer of float32 weights; 1e11 failed in torch, a traceback
    "policy.net_arch": Rule(lambda v: isinstance(v, list) and v != [] and all(
        _is_int(h) and 0 < h <= MAX_WIDTH for h in v),
        f"a non-empty list of layer widths (integers 1 .. {MAX_WIDTH})"),
    "policy.activation": _one_of(ACTIVATIONS),
    "policy.log_std_init": _real(),
}


def _shown(value, limit: int = 200) -> str:
    """``repr(value)`` cut to ``limit`` characters: an error line stays one line to read."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit - 24]}... ({len(text):,} characters)"


def validate(cfg: dict) -> dict:
    """Check ``cfg`` (a full config) against :data:`RULES` and return it; errors name the key
    and what it expects."""
    _check_keys(cfg, DEFAULTS, "")
    for key, rule in RULES.items():
        section, _, sub = key.rpartition(".")
        value = cfg[section][sub] if section else cfg[key]
        if not rule.ok(value):
            expect = rule.expect() if callable(rule.expect) else rule.expect
            raise ValueError(f"training config: {key} must be {expect}, got {_shown(value)}")
    if not isinstance(cfg["overrides"], dict):
        raise ValueError(f"training config: overrides must be a mapping of envs.config fields, "
                         f"got {_shown(cfg['overrides'])}")
    if cfg["eval_seeds"] > cfg["seed"]:
        raise ValueError(f"training config: eval_seeds ({cfg['eval_seeds']}) must stay below the "
                         f"training seed ({cfg['seed']}): evaluation seeds are 0 .. eval_seeds - 1")
    return cfg


def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_finite(x) -> bool:
    """``x`` an int or float (not bool) of finite float value."""
    if not isinstance(x, (int, float)) or isinstance(x, bool):
        return False
    try:
        return math.isfinite(x)
    except OverflowError:  # an int beyond float range
        return False


def learning_rate(value):
    """SB3's ``learning_rate`` from a config value: a number, or ``'linear:<start>'`` for a
    linear decay from ``start`` to 0 over the run (SB3 passes the remaining progress, 1 -> 0)."""
    if isinstance(value, str):
        start = float(parse_value(value[7:]))
        return _Linear(start)
    return float(value)


class _Linear:
    """A picklable linear schedule (SB3 saves the schedule with the model)."""

    def __init__(self, start: float):
        self.start = start

    def __call__(self, progress_remaining: float) -> float:
        return self.start * progress_remaining


def load_config(path: str | None = None, *, sets=None, overrides: dict | None = None,
                **top) -> dict:
    """Defaults, then the YAML file ``path`` (if any), then ``sets`` (``key.sub=value``
    strings), then env ``overrides`` (merged into ``overrides``) and top-level keys ``top``
    (those that are not ``None``); validated."""
    cfg = copy.deepcopy(DEFAULTS)
    if path is not None:
        data = read_yaml(path)
        if data is None:  # not the defaults' 20M-step run: a config file says what to train
            raise ValueError(f"training config {path!r} is empty; give its settings, or "
                             "--scenario for a shipped one")
        if not isinstance(data, dict):
            raise ValueError(f"training config {path}: expected a mapping at the top level")
        _check_keys(data, DEFAULTS, "")
        cfg = merge(cfg, data)
        if cfg["name"] is None:
            cfg["name"] = os.path.splitext(os.path.basename(path))[0]
    cfg = merge(cfg, dotted(sets))
    if overrides:
        cfg["overrides"] = merge(cfg["overrides"], overrides)
    cfg = merge(cfg, {k: v for k, v in top.items() if v is not None})
    return validate(cfg)


def read_yaml(path: str):
    """The contents of the YAML file ``path``; ``ValueError`` naming the file (and the line
    PyYAML stopped at) if it cannot be read or parsed."""
    import yaml

    try:
        with open(path, encoding="utf-8") as f:
            return yaml.load(f, Loader=_unique_key_loader())  # a SafeLoader subclass
    except (OSError, UnicodeDecodeError) as err:
        why = getattr(err, "strerror", None) or err
        raise ValueError(f"training config {path!r} cannot be read: {why}") from None
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        context = ""
        if err.context and err.context_mark:
            context = (f" ({err.context} from line {err.context_mark.line + 1}, column "
                       f"{err.context_mark.column + 1})")
        raise ValueError(f"training config {path!r} is not valid YAML{where}: {err.problem}"
                         f"{context}") from None
    except yaml.YAMLError as err:
        raise ValueError(f"training config {path!r} is not valid YAML: "
                         f"{' '.join(str(err).split())}") from None


def config_path(name: str) -> str:
    """The shipped config ``training/configs/<name>.yaml`` (``name`` checked: letters, digits,
    ``_`` and ``-`` only, so it cannot leave the folder)."""
    if not name or not all(c.isalnum() or c in "_-" for c in name):
        raise ValueError(f"config name {name!r}: use letters, digits, '_' and '-' only")
    path = os.path.join(os.path.dirname(__file__), "configs", f"{name}.yaml")
    if not os.path.exists(path):
        have = sorted(f[:-5] for f in os.listdir(os.path.dirname(path)) if f.endswith(".yaml"))
        raise KeyError(f"no training config {name!r}; shipped configs: {have}")
    return path


def _unique_key_loader():
    """PyYAML's SafeLoader refusing a key given twice in one mapping (it keeps the last one, so
    the first would go silently unused)."""
    import yaml

    class UniqueKeyLoader(yaml.SafeLoader):
        def construct_mapping(self, node, deep=False):
            seen = set()
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=deep)
                try:
                    again = key in seen
                except TypeError:  # an unhashable key: SafeLoader's own error follows
                    break
                if again:
                    raise yaml.constructor.ConstructorError(
                        "while reading a mapping", node.start_mark,
                        f"key {key!r} is given twice (the first would be ignored)",
                        key_node.start_mark)
                seen.add(key)
            return super().construct_mapping(node, deep)

    return UniqueKeyLoader


#: first line of every config.yaml a training run writes (:func:`dump`): ``--overwrite`` replaces
#: only a folder whose config.yaml begins with it, so never a folder of the user's own files
RUN_MARK = "# the settings of a training run, as run (written by python -m training.train)"


def written_by_training(path: str) -> bool:
    """Whether ``path`` is a config.yaml that :func:`dump` wrote (its first line
    :data:`RUN_MARK`)."""
    try:
        with open(path, encoding="utf-8") as f:
            return f.readline().rstrip("\n") == RUN_MARK
    except (OSError, UnicodeDecodeError):
        return False


#: the second line of a run's config.yaml, before the SHA-256 of the YAML after it
DIGEST_MARK = "# sha256 of the settings below, to refuse an edited file: "


def _digest(body: str) -> str:
    return hashlib.sha256(body.encode("utf-8")).hexdigest()


def dump(cfg: dict, path: str) -> None:
    """Write ``cfg`` as YAML (the file a trained model is saved with), marked as a run's
    (:data:`RUN_MARK`) and with the digest of its settings (:data:`DIGEST_MARK`)."""
    import yaml

    body = yaml.safe_dump(cfg, sort_keys=False)
    with open(path, "x", encoding="utf-8", newline="") as f:  # never replaces a saved config
        f.write(f"{RUN_MARK}\n{DIGEST_MARK}{_digest(body)}\n{body}")


def load_run_config(path: str) -> dict:
    """:func:`load_config` of a run's ``config.yaml``, ``ValueError`` if its settings were
    edited after the run wrote them (their digest differs from the file's): a resume, an export
    or a check of unseen seeds would then read settings the model was not trained with (SB3's
    model file keeps its own seed and PPO settings, the env would take the edited ones). A file
    without the digest line (written before it, or by hand) is read as it is."""
    try:
        with open(path, encoding="utf-8", newline="") as f:
            head = [f.readline(), f.readline()]
            body = f.read()
    except (OSError, UnicodeDecodeError):
        return load_config(path)  # which names the file and why it cannot be read
    # line ends as written, or turned into CRLF (git's autocrlf): the same settings
    if head[0].rstrip("\r\n") == RUN_MARK and head[1].startswith(DIGEST_MARK):
        if head[1][len(DIGEST_MARK):].strip() != _digest(body.replace("\r\n", "\n")):
            raise ValueError(f"{path} was edited after the run wrote it (its settings no longer "
                             "match the digest on its second line): the run's model was trained "
                             "with the settings as written. Put the file back as it was, or "
                             "train a new run into another --out")
    return load_config(path)
