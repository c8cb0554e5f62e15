"""Training configs: one YAML file per shipped policy, every hyper-parameter named and checked.

A config is a nested dict; :data:`DEFAULTS` holds every key with its default (the settings that
trained well in the first probe: PPO, 32 envs, ``n_steps`` 128, batch 4096, 5 epochs, MLP
[64, 64] tanh, ``log_std_init`` -1, lr 3e-4, gamma 0.99, lambda 0.95, no entropy bonus,
``VecNormalize`` on observations and rewards, one torch thread). :func:`load_config` reads a YAML
file over the defaults, applies ``key.sub=value`` overrides and rejects unknown keys (with the
closest name), so a misspelt hyper-parameter never goes silently unused.
"""
from __future__ import annotations

import ast
import copy
import difflib
import os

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
    """A command-line value: a Python literal if it parses as one, else the string."""
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def dotted(assignments, what: str = "--set") -> dict:
    """``["ppo.learning_rate=1e-4", ...]`` as a nested dict."""
    out: dict = {}
    for item in assignments or ():
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"{what}: expected key=value, got {item!r}")
        node = out
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = parse_value(value)
    return out


def validate(cfg: dict) -> dict:
    """Check ``cfg`` (a full config) and return it; errors name the key and what it expects."""
    _check_keys(cfg, DEFAULTS, "")
    if cfg["algo"] not in ALGOS:
        raise ValueError(f"training config: algo must be one of {ALGOS}, got {cfg['algo']!r}")
    for key in ("timesteps", "num_envs", "torch_threads", "env_threads", "eval_seeds",
                "checkpoint_every"):
        v = cfg[key]
        lo = 0 if key in ("checkpoint_every", "eval_seeds") else 1
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise ValueError(f"training config: {key} must be an integer >= {lo}, got {v!r}")
    mm = cfg["max_minutes"]
    if mm is not None and (isinstance(mm, bool) or not isinstance(mm, (int, float))
                           or not mm > 0):
        raise ValueError(f"training config: max_minutes must be a number > 0 or null, got {mm!r}")
    if isinstance(cfg["seed"], bool) or not isinstance(cfg["seed"], int) or cfg["seed"] < 0:
        raise ValueError(f"training config: seed must be an integer >= 0, got {cfg['seed']!r}")
    if cfg["eval_seeds"] > cfg["seed"]:
        raise ValueError(f"training config: eval_seeds ({cfg['eval_seeds']}) must stay below the "
                         f"training seed ({cfg['seed']}): evaluation seeds are 0 .. eval_seeds - 1")
    lr = cfg["ppo"]["learning_rate"]
    if not (_positive_number(lr) or (isinstance(lr, str) and lr.startswith("linear:")
                                    and _positive_number(parse_value(lr[7:])))):
        raise ValueError(f"training config: ppo.learning_rate must be a number > 0 or "
                         f"'linear:<start>' (decays to 0 over timesteps), got {lr!r}")
    if not isinstance(cfg["overrides"], dict):
        raise ValueError(f"training config: overrides must be a mapping of envs.config fields, "
                         f"got {cfg['overrides']!r}")
    if cfg["policy"]["activation"] not in ACTIVATIONS:
        raise ValueError(f"training config: policy.activation must be one of {ACTIVATIONS}, got "
                         f"{cfg['policy']['activation']!r}")
    arch = cfg["policy"]["net_arch"]
    if not isinstance(arch, list) or not arch or not all(
            isinstance(h, int) and not isinstance(h, bool) and h > 0 for h in arch):
        raise ValueError(f"training config: policy.net_arch must be a list of layer widths, got "
                         f"{arch!r}")
    if not isinstance(cfg["safety_filter"], bool):
        raise ValueError(f"training config: safety_filter must be true or false, got "
                         f"{cfg['safety_filter']!r}")
    return cfg


def _positive_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and x > 0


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
        import yaml

        with open(path, encoding="utf-8") as f:
            data = yaml.safe_load(f) or {}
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


def dump(cfg: dict, path: str) -> None:
    """Write ``cfg`` as YAML (the file a trained model is saved with)."""
    import yaml

    with open(path, "x", encoding="utf-8") as f:  # never replaces a saved config
        yaml.safe_dump(cfg, f, sort_keys=False)
