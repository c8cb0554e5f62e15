"""The one direction of imports: the core never needs Gymnasium or PettingZoo."""
import subprocess
import sys

_PROBE = """
import sys
import numpy as np
import envs, envs.graph
from envs import make_config
from envs.core.batch import BatchSim
sim = BatchSim(make_config("crowd"), num_envs=2)
sim.reset(np.random.default_rng(0))
sim.step(np.zeros((2, 16, 6)))
bad = sorted(m for m in sys.modules if m.split(".")[0] in {"gymnasium", "pettingzoo", "matplotlib"})
print(",".join(bad))
"""


def test_core_and_config_import_no_gymnasium_pettingzoo_or_matplotlib():
    out = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == ""


def test_the_adapter_is_what_brings_pettingzoo_in():
    probe = "import sys; from envs import rigid_body_sync_v0; print('pettingzoo' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "True"
