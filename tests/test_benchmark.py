"""benchmarks/step_speed.py: it runs, and a missing peer says why it is missing (issue 7 item 1)."""
import importlib.util
import sys
import types
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "step_speed.py"


def _load():
    spec = importlib.util.spec_from_file_location("step_speed", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_mpe2_peer_is_the_installed_simple_spread_or_says_why_not(monkeypatch):
    bench = _load()
    monkeypatch.setitem(sys.modules, "mpe2", None)  # import mpe2 fails
    module, why = bench.mpe2_spread()
    assert module is None and "mpe2 is not installed" in why
    fake = types.ModuleType("mpe2")
    fake.__path__ = []
    fake.__version__ = "9.9"
    monkeypatch.setitem(sys.modules, "mpe2", fake)
    module, why = bench.mpe2_spread()
    assert module is None and "mpe2 9.9 is installed but ships no simple_spread_v4/v3" in why
    v3 = types.ModuleType("mpe2.simple_spread_v3")
    monkeypatch.setitem(sys.modules, "mpe2.simple_spread_v3", v3)
    module, label = bench.mpe2_spread()
    assert module is v3 and label == "mpe2 9.9 simple_spread_v3"


def test_the_benchmark_runs(capsys):
    bench = _load()
    bench.main(["--quick", "--sizes", "10", "--batch", "4", "--envs", "8", "--scale", "10", "60",
                "--repeats", "1", "--no-peers"])
    out = capsys.readouterr().out
    for words in ("ParallelEnv step (dicts)", "BatchSim.step batched", "M agent-steps/s",
                  "BatchSim.reset of 8 envs", "scaling: one env", "machine after the run"):
        assert words in out


def _load_core_ab():
    path = SCRIPT.parent / "core_ab.py"
    spec = importlib.util.spec_from_file_location("core_ab", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_core_ab_imports_a_revisions_core_beside_this_one_and_refuses_a_bad_revision(capsys):
    """benchmarks/core_ab.py: an unknown revision is refused with its name (exit 2); a known one
    is extracted and imported as its own package, beside envs.core, without compiling."""
    import re
    import subprocess
    import tempfile

    bench = _load_core_ab()
    if subprocess.run(["git", "-C", bench.ROOT, "rev-parse", "HEAD"],
                      capture_output=True).returncode != 0:
        import pytest
        pytest.skip("not a git checkout")
    assert bench.main(["no-such-revision"]) == 2
    assert "'no-such-revision' names no commit" in capsys.readouterr().err
    before = set(sys.modules)
    try:
        batch, sha = bench.load_revision("HEAD")
        assert re.fullmatch(r"[0-9a-f]{40}", sha)
        assert batch.__name__ == "core_other.batch" and hasattr(batch, "BatchSim")
        assert batch.__file__.startswith(tempfile.gettempdir())
        import envs.core.batch
        assert batch.BatchSim is not envs.core.batch.BatchSim
    finally:
        for name in set(sys.modules) - before:
            if name.startswith("core_other"):
                del sys.modules[name]
        sys.path[:] = [p for p in sys.path if "rigid-body-sync-core-ab" not in p]


def test_the_rllib_benchmark_without_ray_names_the_extra_in_one_line(monkeypatch, capsys):
    path = Path(__file__).resolve().parent.parent / "benchmarks" / "rllib_speed.py"
    spec = importlib.util.spec_from_file_location("rllib_speed", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "ray" else real(name, *a))
    assert mod.main(["--quick"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: this benchmark needs 'ray'") and "[rllib]" in err
    assert err.count("\n") == 1


def test_bad_counts_are_refused_before_any_timing(capsys):
    import pytest

    bench = _load()
    for argv, says in ((["--sizes", "1"], "--sizes: expected integers >= 2, got 1"),
                       (["--scale", "10", "0"], "--scale: expected integers >= 2, got 0"),
                       (["--envs", "-1"], "--envs: expected integers >= 0, got -1"),
                       (["--repeats", "0"], "--repeats: expected integers >= 1, got 0"),
                       (["--batch", "0"], "--batch: expected integers >= 1, got 0")):
        with pytest.raises(SystemExit) as exc:
            bench.main(argv)
        err = capsys.readouterr()
        assert exc.value.code == 2 and says in err.err and err.out == "", (argv, err)
