"""The scripts behind committed results (``docs/results/analysis.py``,
``docs/results/learned/transfer.py``) never silently replace their output: an existing ``--out``
is refused before any episode runs (exit 2, one line naming the file and ``--overwrite``), the
file left as it was."""
from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPT = os.path.join(ROOT, "docs", "results", "analysis.py")


@pytest.fixture(scope="module")
def analysis():
    spec = importlib.util.spec_from_file_location("results_analysis", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _no_work(*_args, **_kwargs):
    raise AssertionError("the analysis ran although --out was refused")


@pytest.fixture
def no_work(analysis, monkeypatch):
    for name in ("twisted", "balance_spin", "unicycle_spin", "nearby_cap", "potential_rises"):
        monkeypatch.setattr(analysis, name, _no_work)
    return analysis


def test_the_cli_refuses_an_existing_out_before_the_work(tmp_path):
    out = tmp_path / "analysis.json"
    out.write_text("kept\n")
    res = subprocess.run([sys.executable, SCRIPT, "--out", str(out)], cwd=ROOT, check=False,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and str(out) in lines[0] and "--overwrite" in lines[0], res.stderr
    assert res.stdout == ""
    assert out.read_text() == "kept\n"


def test_a_directory_or_a_bad_episode_count_is_refused(no_work, tmp_path, capsys):
    assert no_work.main(["--out", str(tmp_path)]) == 2
    assert no_work.main(["--episodes", "0", "--out", str(tmp_path / "a.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "directory" in err[0] and "--episodes" in err[1]
    assert os.listdir(tmp_path) == []


def test_overwrite_replaces_the_file_whole(no_work, tmp_path, monkeypatch, capsys):
    out = tmp_path / "analysis.json"
    out.write_text("old\n")
    for name in ("twisted", "balance_spin", "unicycle_spin", "potential_rises"):
        monkeypatch.setattr(no_work, name, lambda seeds: {"nan": float("nan")})
    monkeypatch.setattr(no_work, "nearby_cap", lambda seeds, n_nearby: {"n_nearby": n_nearby})
    assert no_work.main(["--episodes", "1", "--out", str(out), "--overwrite"]) == 0
    res = json.loads(out.read_text(), parse_constant=_no_work)  # strict JSON: no NaN
    assert res["twisted"] == {"nan": None}
    assert [res["nearby_cap"][f"n_nearby={k}"]["n_nearby"] for k in (6, 12)] == [6, 12]
    assert sorted(os.listdir(tmp_path)) == ["analysis.json"]  # no temporary file left
    capsys.readouterr()


def test_the_transfer_script_refuses_an_existing_out_before_the_work(tmp_path):
    script = os.path.join(ROOT, "docs", "results", "learned", "transfer.py")
    out = tmp_path / "transfer.json"
    out.write_text("kept\n")
    for target in (out, tmp_path):  # an existing file, a directory
        res = subprocess.run([sys.executable, script, "--out", str(target)], cwd=ROOT,
                             check=False, capture_output=True, text=True, timeout=120)
        assert res.returncode == 2, res.stderr
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and str(target) in lines[0], res.stderr
        assert res.stdout == ""  # no episode ran (each prints its row)
    assert out.read_text() == "kept\n"
