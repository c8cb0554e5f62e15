"""``python -m training.compare``'s refusals and exits, without running episodes: the per-policy
work (:func:`training.compare.compare_one`) is a stub wherever the test gets past the checks."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest
import yaml

import training.shipped as shipped
from training import compare


def _training_seeds(name: str) -> tuple:
    """``(seed, num_envs)`` of shipped policy ``name``'s ``config.yaml``."""
    with open(os.path.join(shipped.shipped_policies()[name][2], "config.yaml")) as f:
        cfg = yaml.safe_load(f)
    return cfg["seed"], cfg["num_envs"]


@pytest.fixture
def calls(monkeypatch):
    """Stubs ``compare_one`` (no results); the list of the seed ranges it was called with."""
    seen = []

    def stub(name, seeds, **kwargs):
        seen.append((name, seeds))
        return []

    monkeypatch.setattr(compare, "compare_one", stub)
    return seen


def _raise(exc):
    def stub(*args, **kwargs):
        raise exc
    return stub


def _lines(err: str) -> list:
    """stderr without compare's ``== <policy>: ...`` progress lines."""
    return [line for line in err.splitlines() if not line.startswith("== ")]


def test_seeds_overlapping_training_starts_are_refused_before_any_work(tmp_path, capsys, calls):
    first, count = _training_seeds("sync")
    out = tmp_path / "cmp"
    rc = compare.main(["--policy", "sync", "--seed", str(first - 10), "--episodes", "20",
                       "--out", str(out), "--quiet"])
    assert rc == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert "shipped policy 'sync'" in err
    assert f"seeds {first - 10}..{first + 9} overlap" in err
    assert f"training seeds of shipped policy 'sync', {first}..{first + count - 1}" in err
    assert f"at {first}..{first + 9};" in err
    assert f"below {first} or from {first + count} on" in err  # the expected value
    assert calls == [] and not out.exists()


def test_training_seeds_are_read_from_the_policy_folders_config(tmp_path, monkeypatch, capsys,
                                                                 calls):
    """A policy trained from seed 50 with 2 envs: seeds 50 and 51 are refused, 49 and 52 not."""
    folder = tmp_path / "policies" / "mine"
    folder.mkdir(parents=True)
    src = shipped.shipped_policies()["sync"][2]
    with np.load(os.path.join(src, "policy.npz")) as data:
        arrays = dict(data)
    meta = dict(json.loads(str(arrays["meta"])), seed=50)  # its own record agrees
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez(folder / "policy.npz", **arrays)
    with open(os.path.join(src, "config.yaml")) as f:
        cfg = yaml.safe_load(f)
    cfg.update(seed=50, num_envs=2, eval_seeds=2)
    (folder / "config.yaml").write_text(yaml.safe_dump(cfg))
    monkeypatch.setattr(shipped, "POLICY_DIR", str(tmp_path / "policies"))

    def cli(seed, episodes):
        return compare.main(["--policy", "mine", "--seed", str(seed), "--episodes",
                             str(episodes), "--quiet"])

    assert cli(51, 5) == 2
    assert "policy 'mine', 50..51 (seed 50, num_envs 2), at 51;" in capsys.readouterr().err
    assert cli(49, 2) == 2
    assert "seeds 49..50 overlap" in capsys.readouterr().err
    assert calls == []
    assert cli(52, 1) == 0 and cli(0, 50) == 0
    assert [(s.start, s.stop) for _, s in calls] == [(52, 53), (0, 50)]


def test_seeds_just_outside_training_starts_are_not_refused(tmp_path, capsys, calls):
    first, count = _training_seeds("sync")
    for seed, episodes in ((first + count, 1), (first - 3, 3), (0, first)):
        assert compare.main(["--policy", "sync", "--seed", str(seed), "--episodes",
                             str(episodes), "--quiet"]) == 0
        assert "error" not in capsys.readouterr().err
    assert [(n, (s.start, s.stop)) for n, s in calls] == [
        ("sync", (first + count, first + count + 1)), ("sync", (first - 3, first)),
        ("sync", (0, first))]


@pytest.mark.parametrize("flag", ["--resume", "--overwrite"])
def test_resume_or_overwrite_without_out_is_refused(flag, capsys, calls):
    assert compare.main(["--policy", "sync", "--episodes", "1", "--quiet", flag]) == 2
    captured = capsys.readouterr()
    assert captured.err == "error: --resume and --overwrite need --out\n"
    assert captured.out == "" and calls == []


def test_missing_matplotlib_is_named_before_any_episode_runs(tmp_path, capsys, calls,
                                                              monkeypatch):
    """Plots to draw and no matplotlib: one line naming the extra and --no-plots, exit 2,
    before any episode or --out (both CLIs); --no-plots or no --out run without it."""
    import importlib.util

    from baselines import evaluate as ev

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "matplotlib" else real(name, *a))
    out = tmp_path / "cmp"
    assert compare.main(["--policy", "sync", "--episodes", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: the plots need matplotlib") and "[render]" in err and \
        "--no-plots" in err and err.count("\n") == 1
    assert calls == [] and not out.exists()
    assert ev.main(["--scenario", "sync", "--policy", "toward", "--episodes", "1", "--out",
                    str(tmp_path / "ev")]) == 2
    assert capsys.readouterr().err.startswith("error: the plots need matplotlib")
    assert not (tmp_path / "ev").exists()
    assert compare.main(["--policy", "sync", "--episodes", "1", "--quiet"]) == 0
    assert compare.main(["--policy", "sync", "--episodes", "1", "--quiet", "--no-plots",
                         "--out", str(out)]) == 0


def _interrupted_main(argv) -> int:
    """``compare.main(argv)``; a ``KeyboardInterrupt`` escaping it fails the test (instead of
    stopping pytest)."""
    try:
        return compare.main(argv)
    except KeyboardInterrupt:
        pytest.fail("KeyboardInterrupt escaped compare.main (a traceback, not one line)")


def test_keyboard_interrupt_prints_one_line_and_exits_130(tmp_path, monkeypatch, capsys):
    out = tmp_path / "cmp"
    monkeypatch.setattr(compare, "compare_one", _raise(KeyboardInterrupt))
    assert _interrupted_main(["--policy", "sync", "--episodes", "1", "--out", str(out),
                              "--quiet"]) == 130
    err = capsys.readouterr().err
    assert _lines(err) == [f"interrupted: finished episodes are in {out} (continue with "
                           "--resume)"], err
    assert (out / "run.json").exists()  # the run is kept, marked for --resume
    monkeypatch.setattr(compare, "compare_one", lambda *a, **k: [])
    assert compare.main(["--policy", "sync", "--episodes", "1", "--out", str(out), "--quiet",
                         "--resume"]) == 0
    # without --out nothing was kept: no line, as baselines.evaluate
    monkeypatch.setattr(compare, "compare_one", _raise(KeyboardInterrupt))
    assert _interrupted_main(["--policy", "sync", "--episodes", "1", "--quiet"]) == 130
    assert _lines(capsys.readouterr().err) == []


def test_key_error_is_printed_without_quotes(monkeypatch, capsys):
    text = "no training config 'nope'; shipped configs: ['sync']"
    monkeypatch.setattr(compare, "compare_one", _raise(KeyError(text)))
    assert compare.main(["--policy", "sync", "--episodes", "1", "--quiet"]) == 2
    assert _lines(capsys.readouterr().err) == [f"error: {text}"]
