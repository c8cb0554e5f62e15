"""JSON files hold no NaN: a metric that is NaN in memory (never synchronized) is written as null,
by every writer of baselines and training, in strict JSON."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from baselines import evaluate as ev
from training.run_dir import write_info


def _strict(text: str):
    """``text`` parsed as strict JSON: ``NaN``, ``Infinity`` and ``-Infinity`` refused."""
    def refuse(name):
        raise ValueError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def _unsynced(**kwargs):
    """An evaluation too short for the bodies to synchronize: first_sync_time is NaN."""
    return ev.evaluate("sync", "passivity", [0, 1], overrides={"max_steps": 3}, **kwargs)


def test_the_strict_parser_refuses_nan():
    with pytest.raises(ValueError, match="NaN"):
        _strict(json.dumps({"first_sync_time": float("nan")}))


def test_a_vec_env_metrics_record_keeps_nan_and_train_info_writes_null(tmp_path):
    pytest.importorskip("stable_baselines3")
    from training import make_vec_env

    v = make_vec_env("sync", 1, seed=0, max_steps=3)
    v.reset()
    for _ in range(3):
        _, _, dones, infos = v.step(np.zeros((v.num_envs, v.action_size), np.float32))
    assert dones.all()
    metrics = infos[0]["metrics"]
    assert isinstance(metrics["first_sync_time"], float) and math.isnan(metrics["first_sync_time"])
    summary = _unsynced(record=False).summary
    assert math.isnan(summary["first_sync_time_median"])
    write_info(str(tmp_path), {"name": "sync", "episode": metrics, "eval": summary})
    held = _strict((tmp_path / "train_info.json").read_text())
    assert held["episode"]["first_sync_time"] is None
    assert held["eval"]["first_sync_time_median"] is None
    assert held["episode"]["length"] == 3 and held["eval"]["episodes"] == 2
    assert math.isnan(metrics["first_sync_time"])  # the record in memory is as it was


def test_evaluate_and_compare_write_nan_as_null(tmp_path):
    from training.compare import write_comparison

    res = _unsynced(out=str(tmp_path / "run"), progress=False)
    res.save(str(tmp_path / "run"), plots=False)
    summary = _strict((tmp_path / "run" / "summary.json").read_text())
    assert summary["summary"]["first_sync_time_median"] is None
    assert [r["first_sync_time"] for r in summary["episodes"]] == [None, None]
    _, results = ev.results_table(["sync"], ["passivity"], episodes=1,
                                  overrides={"max_steps": 3}, plots=False, progress=False,
                                  out=str(tmp_path / "table"))
    assert _strict((tmp_path / "table" / "results.json").read_text())[0]["summary"][
        "first_sync_time_median"] is None
    write_comparison("sync", results, str(tmp_path / "cmp"), plots=False)
    held = _strict((tmp_path / "cmp" / "sync" / "results.json").read_text())
    assert held["results"][0]["summary"]["first_sync_time_median"] is None


ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("folder", ["training/policies", "docs/results"])
def test_every_shipped_json_file_is_strict(folder):
    files = sorted((ROOT / folder).rglob("*.json"))
    assert files, f"no JSON files under {folder}"
    for f in files:
        _strict(f.read_text())  # raises naming the constant
