"""The CLIs when the reader of their stdout has gone (``... | head -3``): exit 141 with no
traceback, and what they wrote to ``--out`` whole."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from baselines.cli import BROKEN_PIPE_EXIT, run_main

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _run_into_closed_pipe(args: list, buffered: bool = True) -> subprocess.CompletedProcess:
    """``python -m args`` with stdout a pipe whose reader closed before the first line (the
    fastest ``head``: deterministic, where reading one line first would race the tool)."""
    read, write = os.pipe()
    os.close(read)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    if not buffered:
        env["PYTHONUNBUFFERED"] = "1"
    try:
        return subprocess.run([sys.executable, "-m", *args], check=False, stdout=write,
                              stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env, timeout=300)
    finally:
        os.close(write)


def _assert_quiet_broken_pipe(done: subprocess.CompletedProcess) -> None:
    assert done.returncode == BROKEN_PIPE_EXIT, done.stderr
    for word in ("Traceback", "BrokenPipeError", "Broken pipe", "Exception ignored"):
        assert word not in done.stderr, done.stderr


@pytest.mark.parametrize("buffered", [True, False])
def test_evaluate_exits_141_quietly_with_its_run_written_whole(buffered, tmp_path):
    out = tmp_path / "run"
    done = _run_into_closed_pipe(["baselines.evaluate", "--scenario", "sync", "--policy",
                                  "passivity", "--episodes", "1", "--override", "max_steps=20",
                                  "--out", str(out), "--quiet"], buffered)
    _assert_quiet_broken_pipe(done)
    # nothing but the first-run compile notice (a worker of pytest -n can meet a cold cache)
    assert [line for line in done.stderr.splitlines()
            if not line.startswith("rigid-body-sync: compiling")] == [], done.stderr
    # the summary and plots come before the table: a closed stdout loses none of them
    summary = json.loads((out / "summary.json").read_text())
    assert summary["summary"]["episodes"] == 1
    assert (out / "episodes.csv").read_text().count("\n") == 2  # header and the one episode
    assert (out / "series.npz").exists() and (out / "position_error.png").exists()


def test_an_evaluate_table_exits_141_quietly(tmp_path):
    done = _run_into_closed_pipe(["baselines.evaluate", "--table", "--scenario", "sync",
                                  "--policy", "passivity", "--episodes", "1", "--override",
                                  "max_steps=20", "--out", str(tmp_path / "t"), "--no-plots",
                                  "--quiet"])
    _assert_quiet_broken_pipe(done)
    assert "| sync | passivity |" in (tmp_path / "t" / "results.md").read_text()


def test_compare_exits_141_quietly(tmp_path):
    out = tmp_path / "cmp"
    done = _run_into_closed_pipe(["training.compare", "--policy", "sync", "--episodes", "1",
                                  "--out", str(out), "--no-plots", "--quiet"])
    _assert_quiet_broken_pipe(done)
    # stopped at its first table: that policy's results are there, whole
    assert json.loads((out / "sync" / "results.json").read_text())["policy"] == "sync"


def test_curves_exits_141_quietly_after_its_first_png(tmp_path):
    out = tmp_path / "curves"
    done = _run_into_closed_pipe(["training.curves", "--out", str(out)], buffered=False)
    _assert_quiet_broken_pipe(done)
    assert len(os.listdir(out)) == 1  # the PNG whose "wrote" line met the closed pipe, whole
    assert os.listdir(out)[0].startswith("curve_")


def test_another_broken_pipe_is_not_taken_for_stdouts():
    """A broken pipe while stdout still has its reader (a worker's connection, say) is an
    error, not a quiet end."""
    def main(argv):
        raise BrokenPipeError(32, "Broken pipe")

    with pytest.raises(BrokenPipeError):
        run_main(main)


def test_run_main_returns_mains_status():
    assert run_main(lambda argv: 7, ["x"]) == 7


def test_the_helpers_module_run_as_a_tool_names_the_tools():
    done = subprocess.run([sys.executable, "-m", "baselines.cli"], check=False, cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 1 and "not a tool" in done.stderr
    for tool in ("baselines.evaluate", "training.compare", "training.train"):
        assert tool in done.stderr
