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
