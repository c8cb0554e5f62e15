"""training.curves and docs/make_figure.py: outputs checked before any work, written whole,
never deleted; bad input and Ctrl-C give one line (exit 2 / 130). Plotting is stubbed: fast."""
from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import pytest

from training import curves

ROOT = Path(__file__).resolve().parents[1]
HEADER = "timesteps,wall_s,episodes,success_rate,collision_rate,e_p_median,e_R_median\n"


def _policies(tmp_path, rows=("100,1.0,2,0.5,0.0,0.2,0.1\n",), names=("alpha", "beta", "gamma")):
    """A fake shipped-policy registry of ``names`` in tmp_path/policies, each with a curve.csv."""
    reg = {}
    for name in names:
        folder = tmp_path / "policies" / name
        folder.mkdir(parents=True)
        (folder / "curve.csv").write_text(HEADER + "".join(rows))
        reg[name] = ("sync", {}, str(folder), "avoidance")
    return reg


@pytest.fixture
def fake(tmp_path, monkeypatch):
    """Three fake policies; plot_policy returns b'new:<name>' instead of drawing."""
    reg = _policies(tmp_path)
    monkeypatch.setattr(curves, "shipped_policies", lambda: reg)
    monkeypatch.setattr(curves, "plot_policy", lambda name, c, eps: f"new:{name}".encode())
    return reg


def _snapshot(folder: Path) -> dict:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _one_line(err: str) -> None:
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err


def test_curves_foreign_png_survives_overwrite(fake, tmp_path, capsys):
    out = tmp_path / "img"
    out.mkdir()
    (out / "curve_mine.png").write_bytes(b"x")
    (out / "curve_alpha.png").write_bytes(b"old")
    assert curves.main(["--out", str(out), "--overwrite"]) == 0
    assert _snapshot(out) == {"curve_mine.png": b"x", "curve_alpha.png": b"new:alpha",
                              "curve_beta.png": b"new:beta", "curve_gamma.png": b"new:gamma"}


def test_curves_shared_folder_without_targets_needs_no_overwrite(fake, tmp_path):
    out = tmp_path / "img"
    out.mkdir()
    (out / "other.png").write_bytes(b"o")
    assert curves.main(["--out", str(out)]) == 0
    assert (out / "other.png").read_bytes() == b"o" and (out / "curve_beta.png").exists()


def test_curves_interrupt_keeps_old_pngs_whole(fake, tmp_path, monkeypatch, capsys):
    out = tmp_path / "img"
    out.mkdir()
    for name in fake:
        (out / f"curve_{name}.png").write_bytes(b"old")
    calls = []

    def plot(name, c, eps):
        calls.append(name)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return f"new:{name}".encode()

    monkeypatch.setattr(curves, "plot_policy", plot)
    assert curves.main(["--out", str(out), "--overwrite"]) == 130
    files = _snapshot(out)
    assert files == {"curve_alpha.png": b"new:alpha", "curve_beta.png": b"old",
                     "curve_gamma.png": b"old"}  # none deleted, none half-written, no temp left
    err = capsys.readouterr().err
    _one_line(err)
    assert err.startswith("interrupted:")


def test_curves_existing_targets_refused_without_overwrite(fake, tmp_path, capsys):
    out = tmp_path / "img"
    out.mkdir()
    (out / "curve_beta.png").write_bytes(b"old")
    (out / "curve_gamma.png").write_bytes(b"old")
    before = _snapshot(out)
    assert curves.main(["--out", str(out)]) == 2
    assert _snapshot(out) == before
    err = capsys.readouterr().err
    _one_line(err)
    assert "curve_beta.png" in err and "curve_gamma.png" in err and "--overwrite" in err
    assert "--resume" not in err  # curves has no --resume


@pytest.mark.parametrize("content", [None, HEADER, HEADER + "100,1.0,0,,,,\n", "a,b\n1,2\n"],
                         ids=["missing", "header-only", "no-episodes", "wrong-columns"])
def test_curves_bad_curve_csv_exit_2_naming_file(tmp_path, monkeypatch, capsys, content):
    reg = _policies(tmp_path)
    bad = Path(reg["beta"][2]) / "curve.csv"
    if content is None:
        bad.unlink()
    else:
        bad.write_text(content)
    monkeypatch.setattr(curves, "shipped_policies", lambda: reg)
    monkeypatch.setattr(curves, "plot_policy", lambda *a, **k: pytest.fail("plotted"))
    out = tmp_path / "img"
    assert curves.main(["--out", str(out)]) == 2
    assert not out.exists()  # nothing written, not even the folder
    err = capsys.readouterr().err
    _one_line(err)
    assert str(bad) in err


def test_curves_plot_policy_renders_png_bytes(tmp_path):
    folder = _policies(tmp_path, names=("one",))["one"][2]
    c = curves.read_curve(os.path.join(folder, "curve.csv"))
    assert curves.plot_policy("one", c, (0.1, 0.05)).startswith(b"\x89PNG")


# docs/make_figure.py ---------------------------------------------------------------------------

@pytest.fixture(scope="module")
def mf():
    spec = importlib.util.spec_from_file_location("make_figure", ROOT / "docs" / "make_figure.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _refused(mf, argv, capsys, monkeypatch, folder: Path) -> str:
    monkeypatch.setattr(mf, "draw", lambda *a, **k: pytest.fail("ran the episode"))
    before = sorted(os.listdir(folder))
    assert mf.main(argv) == 2
    assert sorted(os.listdir(folder)) == before
    err = capsys.readouterr().err
    _one_line(err)
    return err


def test_make_figure_existing_output_refused(mf, tmp_path, capsys, monkeypatch):
    out = tmp_path / "fig.png"
    out.write_bytes(b"old")
    err = _refused(mf, ["--out", str(out)], capsys, monkeypatch, tmp_path)
    assert str(out) in err and "--overwrite" in err and out.read_bytes() == b"old"


def test_make_figure_default_output_refused(mf, capsys, monkeypatch):
    if not mf.DEFAULT_OUT.exists():
        pytest.skip("no tracked figure")
    before = mf.DEFAULT_OUT.read_bytes()
    err = _refused(mf, [], capsys, monkeypatch, mf.DEFAULT_OUT.parent)
    assert "formation_obstacles.png" in err and mf.DEFAULT_OUT.read_bytes() == before


@pytest.mark.parametrize("case", ["directory", "suffix", "missing-folder", "file-as-folder"])
def test_make_figure_bad_out_refused(mf, tmp_path, capsys, monkeypatch, case):
    (tmp_path / "afile").write_bytes(b"a")
    (tmp_path / "sub.png").mkdir()
    out = {"directory": tmp_path / "sub.png", "suffix": tmp_path / "x.txt",
           "missing-folder": tmp_path / "nope" / "y.png",
           "file-as-folder": tmp_path / "afile" / "x.png"}[case]
    err = _refused(mf, ["--out", str(out)], capsys, monkeypatch, tmp_path)
    assert str(out) in err and "expected a .png path in an existing folder" in err


@pytest.mark.parametrize("steps", ["0", "-5", "601", "99999999999"])
def test_make_figure_steps_outside_the_episode_refused(mf, tmp_path, capsys, monkeypatch, steps):
    err = _refused(mf, ["--out", str(tmp_path / "f.png"), "--steps", steps], capsys,
                   monkeypatch, tmp_path)
    assert "--steps" in err and "from 1 to the scenario's max_steps (600)" in err


def test_make_figure_overwrite_replaces_whole(mf, tmp_path, capsys, monkeypatch):
    out = tmp_path / "fig.png"
    out.write_bytes(b"old")
    info = {"position_error": 0.01, "attitude_error": 0.02, "collisions": 0}
    monkeypatch.setattr(mf, "draw", lambda steps: (b"\x89PNGnew", 3, info))
    assert mf.main(["--out", str(out), "--overwrite", "--steps", "4"]) == 0
    assert out.read_bytes() == b"\x89PNGnew" and os.listdir(tmp_path) == ["fig.png"]


def test_make_figure_interrupt_one_line_keeps_old(mf, tmp_path, capsys, monkeypatch):
    out = tmp_path / "fig.png"
    out.write_bytes(b"old")

    def draw(steps):
        raise KeyboardInterrupt

    monkeypatch.setattr(mf, "draw", draw)
    assert mf.main(["--out", str(out), "--overwrite"]) == 130
    err = capsys.readouterr().err
    _one_line(err)
    assert out.read_bytes() == b"old"


def test_curves_of_training_runs_named_by_folder(fake, tmp_path, capsys):
    """--run plots the named run folders (curve.csv + config.yaml), each as curve_<folder>.png,
    instead of the shipped policies; a folder without config.yaml, or two folders of one name,
    are refused before anything is written."""
    runs = []
    for parent, name in (("a", "crowd_first"), ("b", "sync_v1")):
        folder = tmp_path / "runs" / parent / name
        folder.mkdir(parents=True)
        (folder / "curve.csv").write_text(HEADER + "100,1.0,2,0.5,0.0,0.2,0.1\n")
        (folder / "config.yaml").write_text("name: x\nscenario: crowd\n")
        runs.append(str(folder))
    out = tmp_path / "img"
    assert curves.main(["--run", runs[0], "--run", runs[1], "--out", str(out)]) == 0
    assert _snapshot(out) == {"curve_crowd_first.png": b"new:crowd_first",
                              "curve_sync_v1.png": b"new:sync_v1"}
    bare = tmp_path / "runs" / "bare"
    bare.mkdir()
    (bare / "curve.csv").write_text(HEADER + "100,1.0,2,0.5,0.0,0.2,0.1\n")
    twin = tmp_path / "runs" / "c" / "crowd_first"
    twin.mkdir(parents=True)
    for f in ("curve.csv", "config.yaml"):
        (twin / f).write_bytes((Path(runs[0]) / f).read_bytes())
    capsys.readouterr()
    for argv, says in ((["--run", str(bare)], "expected the run's config.yaml"),
                       (["--run", runs[0], "--run", str(twin)], "would both write"),
                       (["--run", str(tmp_path / "none")], "expected a training run's folder")):
        assert curves.main(argv + ["--out", str(tmp_path / "img2")]) == 2
        err = capsys.readouterr().err
        _one_line(err)
        assert says in err, err
        assert not (tmp_path / "img2").exists()


def test_every_recorded_training_run_has_a_plottable_curve():
    """The records of docs/results/learned/runs/ are what --run reads: every one plans."""
    folders = sorted(p for p in (ROOT / "docs" / "results" / "learned" / "runs").iterdir()
                     if p.is_dir())
    jobs = curves.plan_runs("out", [str(p) for p in folders])
    assert [j[0] for j in jobs] == [p.name for p in folders] and len(jobs) >= 10
